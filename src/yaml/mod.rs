//! The one place in reachflow that knows about YAML.
//!
//! Pipeline files are YAML, and the validator has to point at every problem with
//! `file:line:column` and a key path. This module parses the text with
//! [`saphyr_parser`]'s event API, builds a small tree that keeps a position on
//! every node and key ([`Node`], [`Key`]), and turns that tree into a
//! [`serde_json::Value`] plus a [`PosMap`] from JSON pointer to position.
//!
//! # Contract
//!
//! * [`parse`] takes one YAML document and never panics, whatever the text.
//!   It returns `Ok(node)` or every problem it found (`Err(errors)`, sorted by
//!   position). A syntax error stops parsing; the problems found before it are
//!   returned with it. Empty text, or text with only comments, gives a
//!   [`Value::Null`] at 1:1.
//! * Positions ([`Pos`]) are 1-based lines and 1-based columns counted in
//!   Unicode scalar values (chars, not bytes). A node's position is the first
//!   character of its text: the `&anchor` or `!tag` if it has one, the opening
//!   quote of a quoted scalar, the `|`/`>` of a block scalar, the first `-` of a
//!   block sequence, the `[`/`{` of a flow collection, the first key of a block
//!   mapping. An empty value has no character of its own: it is placed where
//!   saphyr puts it, at the `:` of `key:`, just after the `- ` of an empty item.
//! * Plain scalars are resolved with the YAML 1.2 core schema: `null`, `Null`,
//!   `NULL`, `~` and the empty scalar are null; `true`/`True`/`TRUE` and
//!   `false`/`False`/`FALSE` are booleans (`yes`, `on`, ... stay strings);
//!   `[-+]?[0-9]+`, `0x[0-9a-fA-F]+` and `0o[0-7]+` are integers; decimal
//!   floats (`1.5`, `.5`, `1e3`, `-2.5E-3`), `.inf`, `-.inf`, `+.inf` and `.nan`
//!   (each in lower, title or upper case) are floats. An integer that does not
//!   fit in an `i64` is an **error** (it is not silently turned into a float).
//!   A float literal that overflows becomes an infinity.
//!   Quoted (single or double) and block (`|`, `>`) scalars are always strings.
//! * Tags: `!!str` forces a string; `!!int`, `!!float`, `!!bool` and `!!null`
//!   coerce the scalar's text (whatever its style) or report an error; `!!seq`
//!   and `!!map` are accepted on a sequence and a mapping respectively; the
//!   non-specific tag `!` makes a scalar a string. Any other tag is reported as
//!   "tags are not supported".
//! * Anchors and aliases are supported: an alias is a copy of the anchored node
//!   whose own position is the alias's position (the nodes inside the copy keep
//!   the positions of the anchored original). An alias to an unknown anchor is
//!   an error, and parsing goes on after it so that later problems are reported
//!   too. An alias inside the node it refers to is an error. Aliases may copy at
//!   most [`MAX_ALIAS_NODES`] nodes in total (a guard against "billion laughs").
//! * Merge keys (`<<`) are not supported: an error at the key.
//! * In one mapping, a second occurrence of a key is an error at the second key
//!   (``duplicate key `foo` (first at 3:5)``); the first value is kept.
//! * A key must be a scalar: a sequence or mapping used as a key is an error.
//!   A non-string scalar key (`1: x`, `true: y`, `~: z`) becomes its text as a
//!   string key (`"1"`, `"true"`, `"~"`).
//! * A second document in the stream is an error at its start.
//! * Collections may nest at most [`MAX_DEPTH`] levels deep, aliases included;
//!   deeper nesting is an error that stops parsing.
//! * [`to_json`] maps null, booleans, integers, strings, sequences and mappings
//!   onto their JSON counterparts. JSON cannot hold NaN or infinities, so those
//!   floats become the JSON strings `".nan"`, `".inf"` and `"-.inf"`.
//! * [`key_path`] renders a JSON pointer for humans: `/stages/2/patch` is
//!   `stages[2].patch`, the root is `(root)`. Segments made only of ASCII digits
//!   are shown as indices.
//!
//! # How positions are found
//!
//! saphyr's [`Marker`] has a 1-based line and a 0-based column, both counted
//! in chars, and an index in chars; [`Pos`] adds one to the column. Each event
//! carries a [`Span`] whose start is the node's first character, with two
//! exceptions that this module corrects by looking at the text between the
//! previous event and the node (comments skipped): a block scalar starts, for
//! saphyr, at its first content line rather than at its `|`/`>`, and an
//! indentless sequence (`key:` then `- a` at the key's column) after its first
//! `- `.
//!
//! saphyr stops at an unknown alias. To report the problems after it too, the
//! alias is reported, replaced in a copy of the text by a null (`~` and
//! spaces, so no position moves) and the text parsed again, at most
//! 64 times. saphyr is not known to panic, but should it, the panic is caught
//! and reported as an internal error at 1:1 rather than taking the program
//! down (with `panic = "abort"` this safety net does not exist).

use std::collections::HashMap;
use std::fmt;
use std::ops::ControlFlow;
use std::panic::{AssertUnwindSafe, catch_unwind};

use saphyr_parser::{Event, Marker, Parser, ScalarStyle, ScanError, Span, Tag};

/// Deepest nesting of sequences and mappings that [`parse`] accepts.
pub const MAX_DEPTH: usize = 128;

/// Most nodes that aliases may copy, in total, in one document.
pub const MAX_ALIAS_NODES: usize = 100_000;

/// How many unknown aliases are reported before parsing gives up.
const MAX_UNKNOWN_ALIASES: usize = 64;

/// The message saphyr-parser gives for an alias whose anchor is unknown.
const UNKNOWN_ANCHOR_INFO: &str = "while parsing node, found unknown anchor";

/// The handle of the YAML core schema's tags (what `!!` expands to).
const CORE_TAG_PREFIX: &str = "tag:yaml.org,2002:";

/// 1-based line and column.
///
/// Columns count Unicode scalar values (chars), not bytes. `Display` prints
/// `line:col`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Pos {
    /// Line number, starting at 1.
    pub line: usize,
    /// Column number, starting at 1.
    pub col: usize,
}

impl Pos {
    /// The first character of the text, 1:1.
    pub const START: Pos = Pos { line: 1, col: 1 };

    /// Converts a saphyr marker (1-based line, 0-based column) to a `Pos`.
    fn from_marker(mark: Marker) -> Pos {
        Pos {
            line: mark.line().max(1),
            col: mark.col().saturating_add(1),
        }
    }
}

impl Default for Pos {
    fn default() -> Self {
        Pos::START
    }
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.col)
    }
}

/// The value of a YAML node, after scalar resolution.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `null`, `~`, or an empty scalar.
    Null,
    /// `true` or `false`.
    Bool(bool),
    /// An integer that fits in an `i64`.
    Int(i64),
    /// A float, possibly infinite or NaN.
    Float(f64),
    /// A string: quoted, block, or plain text that is not null/bool/number.
    String(String),
    /// A sequence, in document order.
    Seq(Vec<Node>),
    /// A mapping, in document order, without duplicate keys.
    Map(Vec<(Key, Node)>),
}

/// A mapping key: its text and where it starts.
#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    /// The key's text (non-string scalar keys keep their source text).
    pub name: String,
    /// Position of the key's first character.
    pub pos: Pos,
}

/// A YAML node with the position of its first character.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// The node's value.
    pub value: Value,
    /// Position of the node's first character.
    pub pos: Pos,
}

/// One problem found in a YAML text. `Display` is `line:col: message`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{pos}: {message}")]
pub struct YamlError {
    /// Where the problem is.
    pub pos: Pos,
    /// What the problem is, for humans.
    pub message: String,
}

impl YamlError {
    fn new(pos: Pos, message: impl Into<String>) -> Self {
        YamlError {
            pos,
            message: message.into(),
        }
    }
}

/// Parse one YAML document.
///
/// Empty text, or text with only comments, gives `Node { Null, 1:1 }`.
///
/// # Errors
///
/// Returns all problems found (duplicate keys, non-scalar keys, unknown
/// aliases, unsupported tags, out-of-range integers, ...), sorted by
/// position, not just the first. A syntax error stops parsing; it is reported
/// with the scanner's position and message, after the problems found before
/// it.
pub fn parse(text: &str) -> Result<Node, Vec<YamlError>> {
    let mut chars: Vec<char> = text.chars().collect();
    let mut patched: Option<String> = None;
    let mut alias_errors: Vec<YamlError> = Vec::new();
    loop {
        let source = patched.as_deref().unwrap_or(text);
        let outcome = run_pass(source, &chars);
        let mut errors = outcome.errors;
        if let Some(alias) = outcome.unknown_alias {
            alias_errors.push(YamlError::new(
                alias.pos,
                format!(
                    "unknown alias `*{}`: no anchor `&{}` is defined before it",
                    alias.name, alias.name
                ),
            ));
            if alias_errors.len() < MAX_UNKNOWN_ALIASES {
                // Replace `*name` by `~` and spaces (same length, so every
                // position stays put) and parse again to find later problems.
                for (offset, c) in chars
                    .iter_mut()
                    .skip(alias.index)
                    .take(alias.len)
                    .enumerate()
                {
                    *c = if offset == 0 { '~' } else { ' ' };
                }
                patched = Some(chars.iter().collect());
                continue;
            }
            errors.push(YamlError::new(
                alias.pos,
                format!("too many unknown aliases (more than {MAX_UNKNOWN_ALIASES}); stopped here"),
            ));
        }
        errors.extend(alias_errors);
        if errors.is_empty() {
            return Ok(outcome.root.unwrap_or(Node {
                value: Value::Null,
                pos: Pos::START,
            }));
        }
        errors.sort_by_key(|e| e.pos);
        return Err(errors);
    }
}

/// An alias whose anchor saphyr did not know.
struct UnknownAlias {
    /// Char index of the `*`.
    index: usize,
    /// Length in chars of `*name`.
    len: usize,
    /// The alias's name, without `*`.
    name: String,
    /// Position of the `*`.
    pos: Pos,
}

/// What one run of the parser over the text gave.
struct PassOutcome {
    root: Option<Node>,
    errors: Vec<YamlError>,
    unknown_alias: Option<UnknownAlias>,
}

/// Runs saphyr over `source` (whose chars are `chars`) and builds the tree.
fn run_pass(source: &str, chars: &[char]) -> PassOutcome {
    let result = catch_unwind(AssertUnwindSafe(|| {
        let mut builder = Builder::new(chars);
        let mut parser = Parser::new_from_str(source);
        let mut unknown_alias = None;
        while let Some(next) = parser.next_event() {
            match next {
                Ok((event, span)) => {
                    if builder.on_event(event, span).is_break() {
                        break;
                    }
                }
                Err(err) => {
                    match unknown_alias_at(chars, &err) {
                        Some(alias) => unknown_alias = Some(alias),
                        None => {
                            let mut error = syntax_error(&err);
                            if let Some((c, at)) = builder.open_flow() {
                                // The usual cause: a `[` or `{` never closed, which saphyr
                                // only notices lines later.
                                error.message = format!(
                                    "{}; the `{c}` opened at {at} is still open here",
                                    error.message
                                );
                            }
                            builder.errors.push(error);
                        }
                    }
                    break;
                }
            }
        }
        PassOutcome {
            root: builder.root,
            errors: builder.errors,
            unknown_alias,
        }
    }));
    result.unwrap_or_else(|_| PassOutcome {
        root: None,
        errors: vec![YamlError::new(
            Pos::START,
            "internal error in the YAML parser (it panicked on this text)",
        )],
        unknown_alias: None,
    })
}

/// Turns a scanner error into a [`YamlError`] at the scanner's position.
fn syntax_error(err: &ScanError) -> YamlError {
    YamlError::new(Pos::from_marker(*err.marker()), err.info().to_string())
}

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

/// If `err` is saphyr's "unknown anchor" error, describes the alias.
fn unknown_alias_at(chars: &[char], err: &ScanError) -> Option<UnknownAlias> {
    if err.info() != UNKNOWN_ANCHOR_INFO {
        return None;
    }
    let index = err.marker().index();
    if chars.get(index) != Some(&'*') {
        return None;
    }
    let name: String = chars
        .iter()
        .skip(index + 1)
        .take_while(|c| is_anchor_char(**c))
        .collect();
    if name.is_empty() {
        return None;
    }
    Some(UnknownAlias {
        index,
        len: 1 + name.chars().count(),
        name,
        pos: Pos::from_marker(*err.marker()),
    })
}

/// saphyr-parser's definition of a character allowed in an anchor name.
fn is_anchor_char(c: char) -> bool {
    !matches!(
        c,
        '\0' | '\r' | '\n' | ' ' | '\t' | '\u{FEFF}' | ',' | '[' | ']' | '{' | '}'
    )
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

/// What a tag asks for.
enum TagKind {
    Str,
    Int,
    Float,
    Bool,
    Null,
    Seq,
    Map,
    /// `!`: a string for scalars, nothing for collections.
    NonSpecific,
    /// Anything else, with its display form.
    Unsupported(String),
}

/// Builds the tree from saphyr's events.
struct Builder<'a> {
    chars: &'a [char],
    stack: Vec<Frame>,
    anchors: HashMap<usize, Anchored>,
    root: Option<Node>,
    errors: Vec<YamlError>,
    documents: usize,
    alias_nodes: usize,
    /// End of the previous event's span, to find indicators saphyr skips.
    prev_end: Marker,
}

impl<'a> Builder<'a> {
    fn new(chars: &'a [char]) -> Self {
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

    fn on_event(&mut self, event: Event<'_>, span: Span) -> ControlFlow<()> {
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
    fn open_flow(&self) -> Option<(char, Pos)> {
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

fn unsupported_tag(pos: Pos, shown: &str) -> YamlError {
    YamlError::new(pos, format!("tags are not supported (found `{shown}`)"))
}

/// How a tag is written for humans: `!!int`, `!local`, `!<tag:x>`.
fn tag_display(tag: &Tag) -> String {
    if tag.handle == CORE_TAG_PREFIX {
        format!("!!{}", tag.suffix)
    } else if tag.handle == "!" {
        format!("!{}", tag.suffix)
    } else {
        format!("!<{}{}>", tag.handle, tag.suffix)
    }
}

fn classify_tag(tag: &Tag) -> TagKind {
    if tag.handle.is_empty() && tag.suffix == "!" {
        return TagKind::NonSpecific;
    }
    let full = format!("{}{}", tag.handle, tag.suffix);
    match full.strip_prefix(CORE_TAG_PREFIX) {
        Some("str") => TagKind::Str,
        Some("int") => TagKind::Int,
        Some("float") => TagKind::Float,
        Some("bool") => TagKind::Bool,
        Some("null") => TagKind::Null,
        Some("seq") => TagKind::Seq,
        Some("map") => TagKind::Map,
        _ => TagKind::Unsupported(tag_display(tag)),
    }
}

/// Resolves a scalar's value from its text, style and tag; problems go to
/// `errors`.
fn resolve_scalar(
    text: &str,
    style: ScalarStyle,
    tag: Option<&Tag>,
    pos: Pos,
    errors: &mut Vec<YamlError>,
) -> Value {
    let untagged = |errors: &mut Vec<YamlError>| {
        if style == ScalarStyle::Plain {
            resolve_plain(text, pos, errors)
        } else {
            Value::String(text.to_string())
        }
    };
    let Some(tag) = tag else {
        return untagged(errors);
    };
    let mismatch = |errors: &mut Vec<YamlError>, what: &str| {
        errors.push(YamlError::new(
            pos,
            format!("`{text}` is not {what} (tag `{}`)", tag_display(tag)),
        ));
        Value::String(text.to_string())
    };
    match classify_tag(tag) {
        TagKind::Str | TagKind::NonSpecific => Value::String(text.to_string()),
        TagKind::Int => match parse_int(text) {
            IntText::Int(i) => Value::Int(i),
            IntText::OutOfRange => out_of_range(text, pos, errors),
            IntText::NotInt => mismatch(errors, "an integer"),
        },
        TagKind::Float => match (parse_float(text), parse_int(text)) {
            (Some(f), _) => Value::Float(f),
            #[allow(clippy::cast_precision_loss)]
            (None, IntText::Int(i)) => Value::Float(i as f64),
            _ => mismatch(errors, "a float"),
        },
        TagKind::Bool => match parse_bool(text) {
            Some(b) => Value::Bool(b),
            None => mismatch(errors, "a boolean"),
        },
        TagKind::Null => {
            if is_null(text) {
                Value::Null
            } else {
                mismatch(errors, "null")
            }
        }
        TagKind::Seq | TagKind::Map => {
            errors.push(YamlError::new(
                pos,
                format!("tag `{}` cannot be used on a scalar", tag_display(tag)),
            ));
            untagged(errors)
        }
        TagKind::Unsupported(shown) => {
            errors.push(unsupported_tag(pos, &shown));
            untagged(errors)
        }
    }
}

/// Resolves a plain scalar with the YAML 1.2 core schema.
fn resolve_plain(text: &str, pos: Pos, errors: &mut Vec<YamlError>) -> Value {
    if is_null(text) {
        return Value::Null;
    }
    if let Some(b) = parse_bool(text) {
        return Value::Bool(b);
    }
    match parse_int(text) {
        IntText::Int(i) => Value::Int(i),
        IntText::OutOfRange => out_of_range(text, pos, errors),
        IntText::NotInt => match parse_float(text) {
            Some(f) => Value::Float(f),
            None => Value::String(text.to_string()),
        },
    }
}

fn out_of_range(text: &str, pos: Pos, errors: &mut Vec<YamlError>) -> Value {
    errors.push(YamlError::new(
        pos,
        format!("integer `{text}` does not fit in a 64-bit signed integer"),
    ));
    Value::String(text.to_string())
}

fn is_null(text: &str) -> bool {
    matches!(text, "" | "~" | "null" | "Null" | "NULL")
}

fn parse_bool(text: &str) -> Option<bool> {
    match text {
        "true" | "True" | "TRUE" => Some(true),
        "false" | "False" | "FALSE" => Some(false),
        _ => None,
    }
}

/// What a text is, as a core-schema integer.
enum IntText {
    Int(i64),
    OutOfRange,
    NotInt,
}

fn parse_int(text: &str) -> IntText {
    let (digits, radix) = if let Some(hex) = text.strip_prefix("0x") {
        (hex, 16)
    } else if let Some(oct) = text.strip_prefix("0o") {
        (oct, 8)
    } else {
        let unsigned = text.strip_prefix(['-', '+']).unwrap_or(text);
        if unsigned.is_empty() || !unsigned.bytes().all(|b| b.is_ascii_digit()) {
            return IntText::NotInt;
        }
        return match text.parse::<i64>() {
            Ok(i) => IntText::Int(i),
            Err(_) => IntText::OutOfRange,
        };
    };
    if digits.is_empty() || !digits.chars().all(|c| c.is_digit(radix)) {
        return IntText::NotInt;
    }
    match i64::from_str_radix(digits, radix) {
        Ok(i) => IntText::Int(i),
        Err(_) => IntText::OutOfRange,
    }
}

/// Parses a core-schema float:
/// `[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?`, `[-+]?\.inf`, `.nan`.
fn parse_float(text: &str) -> Option<f64> {
    match text {
        ".inf" | ".Inf" | ".INF" | "+.inf" | "+.Inf" | "+.INF" => return Some(f64::INFINITY),
        "-.inf" | "-.Inf" | "-.INF" => return Some(f64::NEG_INFINITY),
        ".nan" | ".NaN" | ".NAN" => return Some(f64::NAN),
        _ => {}
    }
    let bytes = text.as_bytes();
    let mut i = 0;
    let digits_from = |mut i: usize| {
        while bytes.get(i).is_some_and(u8::is_ascii_digit) {
            i += 1;
        }
        i
    };
    if matches!(bytes.first(), Some(b'-' | b'+')) {
        i += 1;
    }
    if bytes.get(i) == Some(&b'.') {
        let end = digits_from(i + 1);
        if end == i + 1 {
            return None;
        }
        i = end;
    } else {
        let end = digits_from(i);
        if end == i {
            return None;
        }
        i = end;
        if bytes.get(i) == Some(&b'.') {
            i = digits_from(i + 1);
        }
    }
    if matches!(bytes.get(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(bytes.get(i), Some(b'-' | b'+')) {
            i += 1;
        }
        let end = digits_from(i);
        if end == i {
            return None;
        }
        i = end;
    }
    if i != bytes.len() {
        return None;
    }
    text.parse::<f64>().ok()
}

/// Where the values of a converted document live: JSON pointer -> positions.
///
/// Built by [`to_json`]. Pointers follow RFC 6901: `""` is the root,
/// `/stages/2/kind` the `kind` entry of the third stage; `~` and `/` in keys
/// are written `~0` and `~1`.
#[derive(Debug, Default, Clone)]
pub struct PosMap {
    entries: HashMap<String, PosEntry>,
}

/// The positions recorded for one pointer.
#[derive(Debug, Clone, Copy)]
struct PosEntry {
    value: Pos,
    key: Option<Pos>,
}

impl PosMap {
    /// Position of the value at `pointer`.
    ///
    /// A pointer with no recorded value (say, a field that is missing) falls
    /// back to its nearest ancestor that has one, and finally to 1:1.
    #[must_use]
    pub fn value_pos(&self, pointer: &str) -> Pos {
        self.lookup(pointer).map_or(Pos::START, |e| e.value)
    }

    /// Position of the key whose value is at `pointer`, for mapping entries;
    /// otherwise (sequence items, the root, unknown pointers) the same as
    /// [`PosMap::value_pos`].
    #[must_use]
    pub fn key_pos(&self, pointer: &str) -> Pos {
        match self.entries.get(pointer) {
            Some(PosEntry { key: Some(key), .. }) => *key,
            _ => self.value_pos(pointer),
        }
    }

    /// The entry at `pointer` or at its nearest recorded ancestor.
    fn lookup(&self, pointer: &str) -> Option<&PosEntry> {
        let mut current = pointer;
        loop {
            if let Some(entry) = self.entries.get(current) {
                return Some(entry);
            }
            match current.rfind('/') {
                Some(cut) => current = &current[..cut],
                None if current.is_empty() => return None,
                None => current = "",
            }
        }
    }

    fn insert(&mut self, pointer: &str, value: Pos, key: Option<Pos>) {
        self.entries
            .insert(pointer.to_string(), PosEntry { value, key });
    }
}

/// Converts a parsed document to JSON, with the position of every value.
///
/// Mappings become objects (`serde_json`'s map type decides the key order),
/// sequences arrays. NaN and infinite floats, which JSON cannot hold, become
/// the strings `".nan"`, `".inf"` and `"-.inf"`.
#[must_use]
pub fn to_json(node: &Node) -> (serde_json::Value, PosMap) {
    let mut map = PosMap::default();
    let mut pointer = String::new();
    let value = json_of(node, &mut pointer, None, &mut map);
    (value, map)
}

fn json_of(
    node: &Node,
    pointer: &mut String,
    key: Option<Pos>,
    map: &mut PosMap,
) -> serde_json::Value {
    use serde_json::Value as J;
    map.insert(pointer, node.pos, key);
    match &node.value {
        Value::Null => J::Null,
        Value::Bool(b) => J::Bool(*b),
        Value::Int(i) => J::from(*i),
        Value::Float(f) => match serde_json::Number::from_f64(*f) {
            Some(n) => J::Number(n),
            None if f.is_nan() => J::String(".nan".to_string()),
            None if *f > 0.0 => J::String(".inf".to_string()),
            None => J::String("-.inf".to_string()),
        },
        Value::String(s) => J::String(s.clone()),
        Value::Seq(items) => {
            let mut out = Vec::with_capacity(items.len());
            for (index, item) in items.iter().enumerate() {
                let len = pointer.len();
                pointer.push('/');
                pointer.push_str(&index.to_string());
                out.push(json_of(item, pointer, None, map));
                pointer.truncate(len);
            }
            J::Array(out)
        }
        Value::Map(entries) => {
            let mut out = serde_json::Map::new();
            for (k, item) in entries {
                let len = pointer.len();
                pointer.push('/');
                push_escaped(pointer, &k.name);
                let value = json_of(item, pointer, Some(k.pos), map);
                pointer.truncate(len);
                out.insert(k.name.clone(), value);
            }
            J::Object(out)
        }
    }
}

/// Appends a pointer segment, escaping `~` as `~0` and `/` as `~1`.
fn push_escaped(pointer: &mut String, segment: &str) {
    for c in segment.chars() {
        match c {
            '~' => pointer.push_str("~0"),
            '/' => pointer.push_str("~1"),
            _ => pointer.push(c),
        }
    }
}

/// Turns a JSON pointer into the key path used in messages.
///
/// `"/stages/2/patch"` gives `stages[2].patch`, `""` gives `(root)`.
/// Segments are unescaped (`~1` is `/`, `~0` is `~`); segments made only of
/// ASCII digits are shown as `[n]`; an empty key is shown as `""`.
#[must_use]
pub fn key_path(pointer: &str) -> String {
    if pointer.is_empty() {
        return "(root)".to_string();
    }
    let rest = pointer.strip_prefix('/').unwrap_or(pointer);
    let mut out = String::new();
    for segment in rest.split('/') {
        if !segment.is_empty() && segment.bytes().all(|b| b.is_ascii_digit()) {
            out.push('[');
            out.push_str(segment);
            out.push(']');
            continue;
        }
        if !out.is_empty() {
            out.push('.');
        }
        if segment.is_empty() {
            out.push_str("\"\"");
        }
        let mut chars = segment.chars().peekable();
        while let Some(c) = chars.next() {
            match (c, chars.peek()) {
                ('~', Some('1')) => {
                    out.push('/');
                    chars.next();
                }
                ('~', Some('0')) => {
                    out.push('~');
                    chars.next();
                }
                _ => out.push(c),
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;
    use std::fmt::Write as _;

    /// A pipeline file of the kind reachflow reads.
    const PIPELINE: &str = r#"# Small orchard run.
name: quickstart
sources:
  - id: bags
    kind: mcap
    paths: ["data/sim/*.mcap"]
    topics:
      rgb: /kinect2/hd/image_color/compressed
      depth: /kinect2/sd/image_depth
    sync_tolerance_ms: 20
defaults: &defaults
  border_px: 8
  max_range_m: 1.5
stages:
  - id: detect
    kind: detect
    inputs: [bags]
    config:
      threshold: 0.35
      patch: 64
  - id: depth
    kind: depth
    inputs:
      - detect
    config: *defaults
  - id: label
    kind: label
    inputs: [depth]
    note: |
      Ground truth comes from the simulator.
      Real bags have none.
    enabled: true
    seed: 0x2A
    limit: ~
experiments:
  - name: "uncertainty"
    strategy: 'margin'
    rounds: 10
    budget: 1e3
    weight: -.5
"#;

    fn pos(line: usize, col: usize) -> Pos {
        Pos { line, col }
    }

    fn ok(text: &str) -> Node {
        match parse(text) {
            Ok(node) => node,
            Err(errors) => panic!("unexpected errors for {text:?}: {errors:?}"),
        }
    }

    fn errs(text: &str) -> Vec<YamlError> {
        match parse(text) {
            Ok(node) => panic!("expected errors for {text:?}, got {node:?}"),
            Err(errors) => errors,
        }
    }

    fn json(text: &str) -> (serde_json::Value, PosMap) {
        to_json(&ok(text))
    }

    fn messages(errors: &[YamlError]) -> Vec<String> {
        errors.iter().map(ToString::to_string).collect()
    }

    #[test]
    fn nested_block_map_positions() {
        let (value, map) = json("a:\n  b:\n    c: 1\n  d: x\ne: true\n");
        assert_eq!(value, json!({"a": {"b": {"c": 1}, "d": "x"}, "e": true}));
        assert_eq!(map.value_pos(""), pos(1, 1));
        assert_eq!(map.key_pos("/a"), pos(1, 1));
        assert_eq!(map.value_pos("/a"), pos(2, 3));
        assert_eq!(map.key_pos("/a/b"), pos(2, 3));
        assert_eq!(map.value_pos("/a/b"), pos(3, 5));
        assert_eq!(map.key_pos("/a/b/c"), pos(3, 5));
        assert_eq!(map.value_pos("/a/b/c"), pos(3, 8));
        assert_eq!(map.key_pos("/a/d"), pos(4, 3));
        assert_eq!(map.value_pos("/a/d"), pos(4, 6));
        assert_eq!(map.key_pos("/e"), pos(5, 1));
        assert_eq!(map.value_pos("/e"), pos(5, 4));
    }

    #[test]
    fn sequence_of_maps_positions() {
        let (value, map) = json("stages:\n  - id: a\n    kind: b");
        assert_eq!(value, json!({"stages": [{"id": "a", "kind": "b"}]}));
        assert_eq!(map.key_pos("/stages/0/kind"), pos(3, 5));
        assert_eq!(map.value_pos("/stages/0/kind"), pos(3, 11));
        assert_eq!(map.value_pos("/stages"), pos(2, 3));
        assert_eq!(map.value_pos("/stages/0"), pos(2, 5));
        assert_eq!(map.key_pos("/stages/0"), pos(2, 5), "items have no key");
        assert_eq!(map.value_pos("/stages/0/id"), pos(2, 9));
    }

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
    fn flow_style_positions() {
        let (value, map) = json("{a: 1, b: [x, y]}");
        assert_eq!(value, json!({"a": 1, "b": ["x", "y"]}));
        assert_eq!(map.value_pos(""), pos(1, 1));
        assert_eq!(map.key_pos("/a"), pos(1, 2));
        assert_eq!(map.value_pos("/a"), pos(1, 5));
        assert_eq!(map.key_pos("/b"), pos(1, 8));
        assert_eq!(map.value_pos("/b"), pos(1, 11));
        assert_eq!(map.value_pos("/b/0"), pos(1, 12));
        assert_eq!(map.value_pos("/b/1"), pos(1, 15));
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
    fn columns_count_chars_not_bytes() {
        let (_, map) = json("ключ: значение\nä: |\n  x\n");
        assert_eq!(map.value_pos("/ключ"), pos(1, 7));
        assert_eq!(map.value_pos("/ä"), pos(2, 4));
        let (_, map) = json("a: 1\r\nb: 2\r\n");
        assert_eq!(map.key_pos("/b"), pos(2, 1));
        assert_eq!(map.value_pos("/b"), pos(2, 4));
    }

    #[test]
    fn plain_scalars_follow_the_core_schema() {
        let (value, _) = json(
            "s: \"1\"\ni: 1\nf: 1.5\nyes_: yes\nneg: -17\nplus: +3\nhex: 0x1F\noct: 0o17\n\
             lead: 007\nexp: 1e3\ndot: .5\ntrail: 2.\nb1: True\nb2: FALSE\non: on\nver: 1.2.3\n\
             sq: '12'\nlit: |\n  12\nminus_hex: -0x1F\n",
        );
        assert_eq!(
            value,
            json!({
                "s": "1", "i": 1, "f": 1.5, "yes_": "yes", "neg": -17, "plus": 3, "hex": 31,
                "oct": 15, "lead": 7, "exp": 1000.0, "dot": 0.5, "trail": 2.0, "b1": true,
                "b2": false, "on": "on", "ver": "1.2.3", "sq": "12", "lit": "12\n",
                "minus_hex": "-0x1F"
            })
        );
        let node = ok("[1, 1.0, '1']");
        let Value::Seq(items) = node.value else {
            panic!("not a sequence: {node:?}");
        };
        assert_eq!(items[0].value, Value::Int(1));
        assert_eq!(items[1].value, Value::Float(1.0));
        assert_eq!(items[2].value, Value::String("1".to_string()));
    }

    #[test]
    fn special_floats_become_strings_in_json() {
        let node = ok("[.inf, -.inf, .NaN, +.INF]");
        let Value::Seq(items) = &node.value else {
            panic!("not a sequence: {node:?}");
        };
        assert_eq!(items[0].value, Value::Float(f64::INFINITY));
        assert_eq!(items[1].value, Value::Float(f64::NEG_INFINITY));
        assert!(matches!(items[2].value, Value::Float(f) if f.is_nan()));
        let (value, _) = to_json(&node);
        assert_eq!(value, json!([".inf", "-.inf", ".nan", ".inf"]));
    }

    #[test]
    fn null_forms() {
        let (value, map) = json("a: null\nb: Null\nc: NULL\nd: ~\ne:\nf: ''\ng: nil\n");
        assert_eq!(
            value,
            json!({"a": null, "b": null, "c": null, "d": null, "e": null, "f": "", "g": "nil"})
        );
        assert_eq!(
            map.value_pos("/e"),
            pos(5, 2),
            "an empty value sits at its `:`"
        );
        for text in ["", "# only a comment\n", "\n\n  # two\n# comments\n", "~"] {
            assert_eq!(
                ok(text),
                Node {
                    value: Value::Null,
                    pos: Pos::START
                },
                "{text:?}"
            );
        }
        // An explicit but empty document is null too, placed where its content would be.
        assert_eq!(ok("---\n").value, Value::Null);
    }

    #[test]
    fn integers_out_of_range_are_errors() {
        let errors =
            errs("a: 9223372036854775807\nb: 9223372036854775808\nc: 0xFFFFFFFFFFFFFFFFF\n");
        assert_eq!(
            messages(&errors),
            [
                "2:4: integer `9223372036854775808` does not fit in a 64-bit signed integer",
                "3:4: integer `0xFFFFFFFFFFFFFFFFF` does not fit in a 64-bit signed integer",
            ]
        );
        let (value, _) = json("-9223372036854775808: -9223372036854775808");
        assert_eq!(
            value,
            json!({"-9223372036854775808": i64::MIN}),
            "keys keep their text"
        );
    }

    #[test]
    fn tags() {
        let (value, _) = json(
            "a: !!str 12\nb: !!int \"12\"\nc: !!float 3\nd: !!bool 'true'\ne: !!null ''\n\
             f: ! 12\ng: !!seq [1]\nh: !!map {x: 1}\ni: !!str\n",
        );
        assert_eq!(
            value,
            json!({"a": "12", "b": 12, "c": 3.0, "d": true, "e": null, "f": "12",
                   "g": [1], "h": {"x": 1}, "i": ""})
        );
        let errors =
            errs("a: !foo x\nb: !!int abc\nc: !!binary aGk=\nd: !!str [1]\ne: !!map [1]\n");
        assert_eq!(
            messages(&errors),
            [
                "1:4: tags are not supported (found `!foo`)",
                "2:4: `abc` is not an integer (tag `!!int`)",
                "3:4: tags are not supported (found `!!binary`)",
                "4:4: tag `!!str` cannot be used on a sequence",
                "5:4: tag `!!map` cannot be used on a sequence",
            ]
        );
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
    fn unknown_aliases_are_reported_with_later_problems() {
        let errors = errs("a: *nope\nb: [*x, 1]\nc: 1\nc: 2\n");
        assert_eq!(
            messages(&errors),
            [
                "1:4: unknown alias `*nope`: no anchor `&nope` is defined before it",
                "2:5: unknown alias `*x`: no anchor `&x` is defined before it",
                "4:1: duplicate key `c` (first at 3:1)",
            ]
        );
        // An alias before its anchor is unknown too.
        let errors = errs("a: *later\nb: &later 1\n");
        assert_eq!(errors.len(), 1);
        assert_eq!(errors[0].pos, pos(1, 4));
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

    #[test]
    fn syntax_errors_report_line_and_column() {
        let errors = errs("a: [1, 2\nb: 3\n");
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(errors[0].pos.line >= 1, "{errors:?}");
        assert!(!errors[0].message.is_empty());

        let errors = errs("a: [1, 2");
        assert_eq!(
            messages(&errors),
            [
                "2:1: while parsing a flow sequence, expected ',' or ']'; the `[` opened at 1:4 is still open here"
            ]
        );

        // An unclosed `[` is noticed lines later; the message points back at it.
        let errors = errs("a:\n  b: [x, {c: 1}\nd: 2\n");
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(
            errors[0]
                .message
                .ends_with("; the `[` opened at 2:6 is still open here"),
            "{errors:?}"
        );
        // Outside any flow collection there is nothing to point back at.
        let errors = errs("a:\n\tb: 1\n");
        assert!(!errors[0].message.contains("still open"), "{errors:?}");

        let errors = errs("a:\n\tb: 1\n");
        assert_eq!(
            messages(&errors),
            ["2:2: tabs disallowed within this context (block indentation)"]
        );

        // Problems found before the syntax error are kept.
        let errors = errs("a: 1\na: 2\nb: [\n");
        assert_eq!(errors.len(), 2, "{errors:?}");
        assert_eq!(errors[0].message, "duplicate key `a` (first at 1:1)");
    }

    #[test]
    fn key_paths() {
        assert_eq!(key_path(""), "(root)");
        assert_eq!(key_path("/stages/2/patch"), "stages[2].patch");
        assert_eq!(key_path("/stages"), "stages");
        assert_eq!(key_path("/0/id"), "[0].id");
        assert_eq!(key_path("/m/0/1"), "m[0][1]");
        assert_eq!(key_path("/topics/a~1b"), "topics.a/b");
        assert_eq!(key_path("/x~0y"), "x~y");
        assert_eq!(key_path("/~01"), "~1", "`~0` is decoded after `~1`");
        assert_eq!(key_path("/a/"), "a.\"\"");
        assert_eq!(key_path("stages/1"), "stages[1]");
    }

    #[test]
    fn pointers_escape_keys_and_fall_back_to_ancestors() {
        let (value, map) = json("a/b:\n  c~d: 1\n");
        assert_eq!(value, json!({"a/b": {"c~d": 1}}));
        assert_eq!(map.key_pos("/a~1b/c~0d"), pos(2, 3));
        assert_eq!(map.value_pos("/a~1b/c~0d"), pos(2, 8));
        assert_eq!(map.value_pos("/a~1b/missing/deeper"), pos(2, 3));
        assert_eq!(map.key_pos("/a~1b/missing"), pos(2, 3));
        assert_eq!(map.value_pos("/nothing"), pos(1, 1));
        assert_eq!(PosMap::default().value_pos("/x"), Pos::START);
    }

    #[test]
    fn pipeline_round_trip() {
        let node = ok(PIPELINE);
        let (value, map) = to_json(&node);
        let defaults = json!({"border_px": 8, "max_range_m": 1.5});
        assert_eq!(
            value,
            json!({
                "name": "quickstart",
                "sources": [{
                    "id": "bags", "kind": "mcap", "paths": ["data/sim/*.mcap"],
                    "topics": {
                        "rgb": "/kinect2/hd/image_color/compressed",
                        "depth": "/kinect2/sd/image_depth"
                    },
                    "sync_tolerance_ms": 20
                }],
                "defaults": defaults,
                "stages": [
                    {"id": "detect", "kind": "detect", "inputs": ["bags"],
                     "config": {"threshold": 0.35, "patch": 64}},
                    {"id": "depth", "kind": "depth", "inputs": ["detect"], "config": defaults},
                    {"id": "label", "kind": "label", "inputs": ["depth"],
                     "note": "Ground truth comes from the simulator.\nReal bags have none.\n",
                     "enabled": true, "seed": 42, "limit": null}
                ],
                "experiments": [{"name": "uncertainty", "strategy": "margin", "rounds": 10,
                                 "budget": 1000.0, "weight": -0.5}]
            })
        );
        assert_eq!(map.key_pos("/stages/0/config/patch"), pos(20, 7));
        assert_eq!(map.value_pos("/stages/0/config/patch"), pos(20, 14));
        assert_eq!(map.value_pos("/stages/1/config"), pos(25, 13));
        assert_eq!(map.value_pos("/stages/1/inputs"), pos(24, 7));
        assert_eq!(map.value_pos("/stages/2/note"), pos(29, 11));
        assert_eq!(map.value_pos("/experiments/0/name"), pos(36, 11));
        assert_eq!(map.key_pos("/sources/0/topics/depth"), pos(9, 7));
        assert_eq!(key_path("/stages/0/config/patch"), "stages[0].config.patch");

        // Every value of the JSON has a position of its own, on a line of the file.
        let lines = PIPELINE.lines().count();
        let mut stack = vec![(String::new(), &value)];
        while let Some((pointer, v)) = stack.pop() {
            let p = map.value_pos(&pointer);
            assert!(p.line >= 1 && p.line <= lines, "{pointer}: {p}");
            match v {
                serde_json::Value::Array(items) => {
                    for (i, item) in items.iter().enumerate() {
                        stack.push((format!("{pointer}/{i}"), item));
                    }
                }
                serde_json::Value::Object(entries) => {
                    for (k, item) in entries {
                        stack.push((format!("{pointer}/{k}"), item));
                    }
                }
                _ => {}
            }
        }
    }

    #[test]
    fn error_display() {
        let e = YamlError {
            pos: pos(3, 5),
            message: "boom".to_string(),
        };
        assert_eq!(e.to_string(), "3:5: boom");
        assert_eq!(pos(12, 1).to_string(), "12:1");
    }

    /// A small deterministic pseudo-random generator (xorshift64).
    struct XorShift(u64);

    impl XorShift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }

        fn below(&mut self, n: usize) -> usize {
            usize::try_from(self.next() % (n as u64)).unwrap_or(0)
        }
    }

    /// Parses `text` and converts the result, checking the result is sane.
    fn exercise(text: &str) {
        match parse(text) {
            Ok(node) => {
                let (_, map) = to_json(&node);
                let _ = map.value_pos("/stages/0/kind");
                let _ = map.key_pos("/stages/0/kind");
            }
            Err(errors) => {
                assert!(!errors.is_empty(), "Err with no problem for {text:?}");
                for e in &errors {
                    assert!(e.pos.line >= 1 && e.pos.col >= 1, "{e:?} for {text:?}");
                    assert!(
                        !e.message.starts_with("internal error"),
                        "saphyr panicked on {text:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn no_panic_on_prefixes() {
        for (end, _) in PIPELINE.char_indices() {
            exercise(&PIPELINE[..end]);
        }
        exercise(PIPELINE);
    }

    #[test]
    fn no_panic_on_mutations() {
        const ALPHABET: &[u8] = b" \t\n\r-:?,[]{}#&*!|>'\"%@`~.0123456789abcxyz<=\\";
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        let base = PIPELINE.as_bytes();
        let ascii: Vec<usize> = (0..base.len()).filter(|&i| base[i].is_ascii()).collect();
        for _ in 0..600 {
            let mut bytes = base.to_vec();
            for _ in 0..=rng.below(4) {
                let at = ascii[rng.below(ascii.len())];
                match rng.below(3) {
                    0 => bytes[at] = ALPHABET[rng.below(ALPHABET.len())],
                    1 => bytes[at] = u8::try_from(rng.below(128)).unwrap_or(b' '),
                    _ => bytes[at] ^= 1 << rng.below(7),
                }
            }
            // Only ASCII bytes were changed, to ASCII bytes: still UTF-8.
            let text = String::from_utf8(bytes).expect("mutations keep UTF-8");
            exercise(&text);
        }
    }

    #[test]
    fn no_panic_on_odd_texts() {
        for text in [
            "\u{FEFF}a: 1",
            "\u{FEFF}",
            "\0",
            "---\n---\n",
            "...\n",
            "%YAML 1.2\n---\na: 1",
            "%TAG !e! tag:e.com,2000:\n--- !e!x 1",
            "&a",
            "*",
            "&a *a",
            "? ",
            ": ",
            "- - - -",
            "{",
            "}",
            "[",
            "]",
            "'",
            "\"\\",
            "|",
            ">-2\n",
            "a: |0\n",
            "!",
            "!<",
            "key: !!int",
            "- &x\n- *x\n- *x",
            "a: &x\n  b: *x",
            "[a: 1, b]",
            "{? a}",
            "\t",
            "a:\r\n  - b\r",
        ] {
            exercise(text);
        }
    }
}
