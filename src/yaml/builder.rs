//! Builds a [`Node`] tree from saphyr's events. Positions follow the module's contract (a block
//! scalar is moved back to its `|`/`>`, an indentless sequence to its first `-`); anchors,
//! aliases, mapping keys (duplicate, merge, non-scalar) and the depth and alias limits are
//! checked here. Problems are collected in `errors`; one that stops parsing makes
//! [`Builder::on_event`] return `Break`.

use std::collections::HashMap;
use std::ops::ControlFlow;

use saphyr_parser::{Event, Marker, ScalarStyle, Span, Tag};

use super::scalars::{TagKind, classify_tag, resolve_scalar, tag_display, unsupported_tag};
use super::{Key, MAX_ALIAS_NODES, MAX_DEPTH, Node, Pos, Value, YamlError};

/// The char at 1-based `pos` (lines end at `\n`), if there is one.
fn char_at_pos(chars: &[char], pos: Pos) -> Option<char> {
    let line_start = match pos.line {
        0 | 1 => 0,
        n => {
            chars
                .iter()
                .enumerate()
                .filter(|(_, c)| **c == '\n')
                .nth(n - 2)?
                .0
                + 1
        }
    };
    let c = *chars.get(line_start + pos.col.checked_sub(1)?)?;
    (c != '\n').then_some(c)
}

fn is_break(c: char) -> bool {
    matches!(c, '\r' | '\n')
}

fn is_blank_or_break(c: char) -> bool {
    matches!(c, ' ' | '\t' | '\r' | '\n')
}

/// What a mapping frame expects next.
enum Pending {
    /// A key.
    Key,
    /// The value of this (valid, new) key.
    Value(Key),
    /// A value to drop (its key was a duplicate, a merge key, or not a scalar).
    Skip,
}

/// An open collection.
enum Frame {
    Seq {
        pos: Pos,
        anchor: usize,
        items: Vec<Node>,
    },
    Map {
        pos: Pos,
        anchor: usize,
        entries: Vec<(Key, Node)>,
        pending: Pending,
        seen: HashMap<String, Pos>,
    },
}

/// A node registered under an anchor id.
struct Anchored {
    node: Node,
    /// Source text, for scalars (used when the alias is a mapping key).
    text: Option<String>,
    /// Number of nodes in `node`.
    size: usize,
    /// Nesting depth of collections in `node` (0 for a scalar).
    depth: usize,
}

/// The text of a scalar, as needed when it turns out to be a mapping key.
struct KeyText {
    text: String,
    /// Plain (unquoted) style: only a plain `<<` is a merge key.
    plain: bool,
}

/// Builds the tree from saphyr's events.
pub(super) struct Builder<'a> {
    chars: &'a [char],
    stack: Vec<Frame>,
    anchors: HashMap<usize, Anchored>,
    pub(super) root: Option<Node>,
    pub(super) errors: Vec<YamlError>,
    documents: usize,
    alias_nodes: usize,
    /// End of the previous event's span, to find indicators saphyr skips.
    prev_end: Marker,
}

impl<'a> Builder<'a> {
    pub(super) fn new(chars: &'a [char]) -> Self {
        Builder {
            chars,
            stack: Vec::new(),
            anchors: HashMap::new(),
            root: None,
            errors: Vec::new(),
            documents: 0,
            alias_nodes: 0,
            prev_end: Marker::new(0, 1, 0),
        }
    }

    pub(super) fn on_event(&mut self, event: Event<'_>, span: Span) -> ControlFlow<()> {
        let flow = self.handle(event, span);
        self.prev_end = span.end;
        flow
    }

    fn handle(&mut self, event: Event<'_>, span: Span) -> ControlFlow<()> {
        let start = Pos::from_marker(span.start);
        match event {
            Event::Nothing | Event::StreamStart | Event::StreamEnd | Event::DocumentEnd => {
                ControlFlow::Continue(())
            }
            Event::DocumentStart(_) => {
                self.documents += 1;
                if self.documents > 1 {
                    return self.fatal(
                        start,
                        "only one YAML document is allowed; a second document starts here",
                    );
                }
                ControlFlow::Continue(())
            }
            Event::Scalar(text, style, anchor, tag) => {
                self.on_scalar(&text, style, anchor, tag.as_deref(), span);
                ControlFlow::Continue(())
            }
            Event::Alias(id) => self.on_alias(id, start),
            Event::SequenceStart(anchor, tag) => {
                self.on_collection_start(false, anchor, tag.as_deref(), span)
            }
            Event::MappingStart(anchor, tag) => {
                self.on_collection_start(true, anchor, tag.as_deref(), span)
            }
            Event::SequenceEnd | Event::MappingEnd => {
                self.on_collection_end();
                ControlFlow::Continue(())
            }
        }
    }

    /// Records an error that stops parsing.
    fn fatal(&mut self, pos: Pos, message: impl Into<String>) -> ControlFlow<()> {
        self.errors.push(YamlError::new(pos, message));
        ControlFlow::Break(())
    }

    fn on_scalar(
        &mut self,
        text: &str,
        style: ScalarStyle,
        anchor: usize,
        tag: Option<&Tag>,
        span: Span,
    ) {
        let start = Pos::from_marker(span.start);
        let pos = if matches!(style, ScalarStyle::Literal | ScalarStyle::Folded)
            && anchor == 0
            && tag.is_none()
        {
            // saphyr places a block scalar at its first content line.
            self.find_indicator(span.start, |c, _| c == '|' || c == '>')
                .unwrap_or(start)
        } else {
            start
        };
        let value = if self.expects_key() && tag.is_none() {
            // A key keeps its text, so how it would resolve is no problem.
            resolve_scalar(text, style, None, pos, &mut Vec::new())
        } else {
            resolve_scalar(text, style, tag, pos, &mut self.errors)
        };
        let key_text = KeyText {
            text: text.to_string(),
            plain: style == ScalarStyle::Plain,
        };
        self.complete(Node { value, pos }, anchor, Some(key_text));
    }

    fn on_alias(&mut self, id: usize, start: Pos) -> ControlFlow<()> {
        let Some(anchored) = self.anchors.get(&id) else {
            // saphyr knows the anchor, but its node is still open.
            self.errors.push(YamlError::new(
                start,
                "alias refers to the node that contains it (recursive alias)",
            ));
            self.attach_placeholder(start);
            return ControlFlow::Continue(());
        };
        if self.stack.len() + anchored.depth > MAX_DEPTH {
            return self.fatal(
                start,
                format!("this alias nests collections deeper than {MAX_DEPTH} levels"),
            );
        }
        self.alias_nodes = self.alias_nodes.saturating_add(anchored.size);
        if self.alias_nodes > MAX_ALIAS_NODES {
            return self.fatal(
                start,
                format!("aliases copy more than {MAX_ALIAS_NODES} nodes in total"),
            );
        }
        let mut node = anchored.node.clone();
        node.pos = start;
        let key_text = anchored
            .text
            .clone()
            .map(|text| KeyText { text, plain: false });
        self.complete(node, 0, key_text);
        ControlFlow::Continue(())
    }

    fn on_collection_start(
        &mut self,
        is_map: bool,
        anchor: usize,
        tag: Option<&Tag>,
        span: Span,
    ) -> ControlFlow<()> {
        let start = Pos::from_marker(span.start);
        if self.stack.len() >= MAX_DEPTH {
            return self.fatal(
                start,
                format!("collections are nested deeper than {MAX_DEPTH} levels"),
            );
        }
        self.check_collection_tag(tag, is_map, start);
        if is_map {
            self.stack.push(Frame::Map {
                pos: start,
                anchor,
                entries: Vec::new(),
                pending: Pending::Key,
                seen: HashMap::new(),
            });
            return ControlFlow::Continue(());
        }
        let pos =
            if anchor == 0 && tag.is_none() && !matches!(self.char_at(span.start), Some('-' | '['))
            {
                // saphyr places an indentless sequence (`key:\n- a`) after its
                // first `- `.
                self.find_indicator(span.start, |c, next| {
                    c == '-' && next.is_none_or(is_blank_or_break)
                })
                .unwrap_or(start)
            } else {
                start
            };
        self.stack.push(Frame::Seq {
            pos,
            anchor,
            items: Vec::new(),
        });
        ControlFlow::Continue(())
    }

    fn on_collection_end(&mut self) {
        let Some(frame) = self.stack.pop() else {
            return;
        };
        let (value, pos, anchor) = match frame {
            Frame::Seq { pos, anchor, items } => (Value::Seq(items), pos, anchor),
            Frame::Map {
                pos,
                anchor,
                entries,
                ..
            } => (Value::Map(entries), pos, anchor),
        };
        self.complete(Node { value, pos }, anchor, None);
    }

    /// Stands in for a node that could not be built: a null value, or, in
    /// key position, a key whose entry is dropped (the error is already
    /// reported).
    fn attach_placeholder(&mut self, pos: Pos) {
        if let Some(Frame::Map { pending, .. }) = self.stack.last_mut()
            && matches!(pending, Pending::Key)
        {
            *pending = Pending::Skip;
            return;
        }
        self.attach(
            Node {
                value: Value::Null,
                pos,
            },
            None,
        );
    }
}

impl Builder<'_> {
    /// The innermost open flow collection (`[` or `{`) and where it starts.
    pub(super) fn open_flow(&self) -> Option<(char, Pos)> {
        self.stack.iter().rev().find_map(|frame| {
            let (Frame::Seq { pos, .. } | Frame::Map { pos, .. }) = frame;
            let c = char_at_pos(self.chars, *pos)?;
            matches!(c, '[' | '{').then_some((c, *pos))
        })
    }

    /// The char at a marker, if the marker is inside the text.
    fn char_at(&self, mark: Marker) -> Option<char> {
        self.chars.get(mark.index()).copied()
    }

    /// Whether the next complete node is a mapping key.
    fn expects_key(&self) -> bool {
        matches!(
            self.stack.last(),
            Some(Frame::Map {
                pending: Pending::Key,
                ..
            })
        )
    }

    /// Finds the first char matching `pred` (given the char and the one after
    /// it) between the end of the previous event and `to`, outside comments.
    ///
    /// saphyr places a block scalar at its first content line and an
    /// indentless sequence after its first `- `; this finds the `|`/`>` or
    /// the `-` those nodes really start with.
    fn find_indicator(&self, to: Marker, pred: impl Fn(char, Option<char>) -> bool) -> Option<Pos> {
        let from = self.prev_end;
        let end = to.index().min(self.chars.len());
        let mut line = from.line().max(1);
        let mut col = from.col();
        let mut in_comment = false;
        let mut before = from
            .index()
            .checked_sub(1)
            .and_then(|i| self.chars.get(i).copied());
        for i in from.index()..end {
            let Some(&c) = self.chars.get(i) else {
                break;
            };
            let next = self.chars.get(i + 1).copied();
            if is_break(c) {
                in_comment = false;
                if !(c == '\r' && next == Some('\n')) {
                    line += 1;
                    col = 0;
                }
            } else {
                if !in_comment {
                    if c == '#' && before.is_none_or(is_blank_or_break) {
                        in_comment = true;
                    } else if pred(c, next) {
                        return Some(Pos { line, col: col + 1 });
                    }
                }
                if c != '\u{FEFF}' {
                    col += 1;
                }
            }
            before = Some(c);
        }
        None
    }

    /// Reports a tag on a sequence (`is_map == false`) or mapping that is not
    /// `!!seq`/`!!map`/`!`.
    fn check_collection_tag(&mut self, tag: Option<&Tag>, is_map: bool, pos: Pos) {
        let Some(tag) = tag else {
            return;
        };
        let what = if is_map { "mapping" } else { "sequence" };
        match classify_tag(tag) {
            TagKind::NonSpecific => {}
            TagKind::Seq if !is_map => {}
            TagKind::Map if is_map => {}
            TagKind::Unsupported(shown) => self.errors.push(unsupported_tag(pos, &shown)),
            _ => self.errors.push(YamlError::new(
                pos,
                format!("tag `{}` cannot be used on a {what}", tag_display(tag)),
            )),
        }
    }

    /// Registers a finished node under its anchor (if any) and attaches it.
    fn complete(&mut self, node: Node, anchor: usize, key_text: Option<KeyText>) {
        if anchor != 0 {
            let (size, depth) = measure(&node);
            self.anchors.insert(
                anchor,
                Anchored {
                    node: node.clone(),
                    text: key_text.as_ref().map(|k| k.text.clone()),
                    size,
                    depth,
                },
            );
        }
        self.attach(node, key_text);
    }

    /// Attaches a finished node to the open collection, or makes it the root.
    fn attach(&mut self, node: Node, key_text: Option<KeyText>) {
        match self.stack.last_mut() {
            None => {
                if self.root.is_none() {
                    self.root = Some(node);
                }
            }
            Some(Frame::Seq { items, .. }) => items.push(node),
            Some(Frame::Map {
                entries,
                pending,
                seen,
                ..
            }) => match std::mem::replace(pending, Pending::Key) {
                Pending::Value(key) => entries.push((key, node)),
                Pending::Skip => {}
                Pending::Key => {
                    *pending = match key_text {
                        None => {
                            self.errors.push(YamlError::new(
                                node.pos,
                                format!(
                                    "a mapping key must be a scalar, not a {}",
                                    kind_name(&node.value)
                                ),
                            ));
                            Pending::Skip
                        }
                        Some(KeyText { text, plain: true }) if text == "<<" => {
                            self.errors.push(YamlError::new(
                                node.pos,
                                "merge keys (`<<`) are not supported; write the entries out",
                            ));
                            Pending::Skip
                        }
                        Some(KeyText { text, .. }) => {
                            if let Some(first) = seen.get(&text) {
                                self.errors.push(YamlError::new(
                                    node.pos,
                                    format!("duplicate key `{text}` (first at {first})"),
                                ));
                                Pending::Skip
                            } else {
                                seen.insert(text.clone(), node.pos);
                                Pending::Value(Key {
                                    name: text,
                                    pos: node.pos,
                                })
                            }
                        }
                    };
                }
            },
        }
    }
}

/// "sequence", "mapping" or "scalar".
fn kind_name(value: &Value) -> &'static str {
    match value {
        Value::Seq(_) => "sequence",
        Value::Map(_) => "mapping",
        _ => "scalar",
    }
}

/// Number of nodes in `node` and its nesting depth of collections.
fn measure(node: &Node) -> (usize, usize) {
    match &node.value {
        Value::Seq(items) => items.iter().fold((1, 1), |(size, depth), item| {
            let (s, d) = measure(item);
            (size.saturating_add(s), depth.max(d + 1))
        }),
        Value::Map(entries) => entries.iter().fold((1, 1), |(size, depth), (_, item)| {
            let (s, d) = measure(item);
            (size.saturating_add(s).saturating_add(1), depth.max(d + 1))
        }),
        _ => (1, 0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaml::tests::{errs, json, messages, ok, pos};
    use crate::yaml::{parse, to_json};
    use serde_json::json;
    use std::fmt::Write as _;

    #[test]
    fn indentless_sequence_starts_at_its_dash() {
        let (value, map) = json("c:\n- x\n- y\nd:\n- # note\n  z\n");
        assert_eq!(value, json!({"c": ["x", "y"], "d": ["z"]}));
        assert_eq!(map.value_pos("/c"), pos(2, 1));
        assert_eq!(map.value_pos("/c/0"), pos(2, 3));
        assert_eq!(map.value_pos("/c/1"), pos(3, 3));
        assert_eq!(map.value_pos("/d"), pos(5, 1));
        assert_eq!(map.value_pos("/d/0"), pos(6, 3));
    }

    #[test]
    fn block_and_quoted_scalar_positions() {
        let (value, map) = json("a: |\n  line\nb: >-\n  folded\n  text\nc: 'q'\nd: \"dq\"\n");
        assert_eq!(
            value,
            json!({"a": "line\n", "b": "folded text", "c": "q", "d": "dq"})
        );
        assert_eq!(map.value_pos("/a"), pos(1, 4));
        assert_eq!(map.value_pos("/b"), pos(3, 4));
        assert_eq!(map.value_pos("/c"), pos(6, 4));
        assert_eq!(map.value_pos("/d"), pos(7, 4));
        let (_, map) = json("- |  # a comment with | and >\n  x\n- >\n");
        assert_eq!(map.value_pos("/0"), pos(1, 3));
        assert_eq!(map.value_pos("/1"), pos(3, 3));
    }

    #[test]
    fn duplicate_keys_are_all_reported() {
        let errors = errs("a: 1\nb:\n  c: 1\n  c: 2\na: 3\nd: [x]\n");
        assert_eq!(
            messages(&errors),
            [
                "4:3: duplicate key `c` (first at 3:3)",
                "5:1: duplicate key `a` (first at 1:1)",
            ]
        );
        // Keys compare by text, whatever their style.
        let errors = errs("{1: a, '1': b}");
        assert_eq!(messages(&errors), ["1:8: duplicate key `1` (first at 1:2)"]);
    }

    #[test]
    fn non_scalar_and_merge_keys_are_errors() {
        let errors = errs("? [a, b]\n: 1\n{x: 1}: 2\nok: 3\n");
        assert_eq!(
            messages(&errors),
            [
                "1:3: a mapping key must be a scalar, not a sequence",
                "3:1: a mapping key must be a scalar, not a mapping",
            ]
        );
        let errors = errs("base: &b {x: 1}\nderived:\n  <<: *b\n  y: 2\n");
        assert_eq!(
            messages(&errors),
            ["3:3: merge keys (`<<`) are not supported; write the entries out"]
        );
        // A quoted `<<` is an ordinary key.
        let (value, _) = json("'<<': 1");
        assert_eq!(value, json!({"<<": 1}));
    }

    #[test]
    fn scalar_keys_become_strings() {
        let (value, map) = json("1: x\ntrue: y\n~: z\n0x10: w\n1.5: v\n");
        assert_eq!(
            value,
            json!({"1": "x", "true": "y", "~": "z", "0x10": "w", "1.5": "v"})
        );
        assert_eq!(map.key_pos("/0x10"), pos(4, 1));
    }

    #[test]
    fn anchors_and_aliases() {
        let text =
            "base: &b\n  x: 1\n  y: [a]\ncopy: *b\nname: &n stage\nlist: [*n, *n]\n*n : key\n";
        let node = ok(text);
        let (value, map) = to_json(&node);
        assert_eq!(
            value,
            json!({"base": {"x": 1, "y": ["a"]}, "copy": {"x": 1, "y": ["a"]},
                   "name": "stage", "list": ["stage", "stage"], "stage": "key"})
        );
        assert_eq!(
            map.value_pos("/base"),
            pos(1, 7),
            "an anchored node starts at `&`"
        );
        assert_eq!(
            map.value_pos("/copy"),
            pos(4, 7),
            "an alias is where the alias is"
        );
        assert_eq!(
            map.value_pos("/copy/x"),
            pos(2, 6),
            "inside a copy, nodes keep the anchored positions"
        );
        assert_eq!(map.value_pos("/list/1"), pos(6, 12));
        assert_eq!(map.key_pos("/stage"), pos(7, 1));
    }

    #[test]
    fn recursive_alias_is_an_error() {
        let errors = errs("a: &x [1, *x]\n");
        assert_eq!(
            messages(&errors),
            ["1:11: alias refers to the node that contains it (recursive alias)"]
        );
        let errors = errs("&x {*x : 1, y: 2}\n");
        assert_eq!(
            messages(&errors),
            ["1:5: alias refers to the node that contains it (recursive alias)"],
            "as a key, the entry is dropped without a second error"
        );
    }

    #[test]
    fn alias_bombs_and_deep_nesting_are_bounded() {
        let mut text = String::from("a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n");
        for i in 1..10 {
            let p = i - 1;
            let items = vec![format!("*a{p}"); 10].join(", ");
            let _ = writeln!(text, "a{i}: &a{i} [{items}]");
        }
        let errors = errs(&text);
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(
            errors[0].message.contains("aliases copy more than"),
            "{errors:?}"
        );

        // saphyr has its own limit (255 flow levels), met first for very deep text.
        let deep = format!("{}{}", "[".repeat(10_000), "]".repeat(10_000));
        assert_eq!(errs(&deep).len(), 1);
        let deep = format!("{}{}", "[".repeat(200), "]".repeat(200));
        let errors = errs(&deep);
        assert_eq!(
            messages(&errors),
            [format!(
                "1:{}: collections are nested deeper than {MAX_DEPTH} levels",
                MAX_DEPTH + 1
            )]
        );
        let ok_depth = format!("{}{}", "[".repeat(MAX_DEPTH), "]".repeat(MAX_DEPTH));
        assert!(parse(&ok_depth).is_ok());

        // Aliases cannot be used to nest deeper either.
        let half = MAX_DEPTH / 2 + 1;
        let text = format!(
            "a: &a {}{}\nb: {}*a{}\n",
            "[".repeat(half),
            "]".repeat(half),
            "[".repeat(half),
            "]".repeat(half)
        );
        let errors = errs(&text);
        assert!(errors[0].message.contains("deeper than"), "{errors:?}");
    }

    #[test]
    fn more_than_one_document_is_an_error() {
        let errors = errs("a: 1\n---\nb: 2\n");
        assert_eq!(
            messages(&errors),
            ["2:1: only one YAML document is allowed; a second document starts here"]
        );
        assert!(parse("---\na: 1\n...\n").is_ok());
    }
}
