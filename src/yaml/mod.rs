//! The one place in reachflow that knows about YAML.
//!
//! Pipeline files are YAML, and the validator has to point at every problem with
//! `file:line:column` and a key path. This module parses the text with
//! [`saphyr_parser`]'s event API, builds a small tree that keeps a position on
//! every node and key ([`Node`], [`Key`]), and turns that tree into a
//! [`serde_json::Value`] plus a [`PosMap`] from JSON pointer to position.
//! It uses no other module of reachflow, so any layer may use it.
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
//!
//! [`Marker`]: saphyr_parser::Marker
//! [`Span`]: saphyr_parser::Span

use std::panic::{AssertUnwindSafe, catch_unwind};

use saphyr_parser::{Parser, ScanError};

mod builder;
mod positions;
mod scalars;

use builder::Builder;
pub use positions::{Pos, PosMap, key_path, to_json};

/// Deepest nesting of sequences and mappings that [`parse`] accepts.
pub const MAX_DEPTH: usize = 128;

/// Most nodes that aliases may copy, in total, in one document.
pub const MAX_ALIAS_NODES: usize = 100_000;

/// How many unknown aliases are reported before parsing gives up.
const MAX_UNKNOWN_ALIASES: usize = 64;

/// The message saphyr-parser gives for an alias whose anchor is unknown.
const UNKNOWN_ANCHOR_INFO: &str = "while parsing node, found unknown anchor";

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

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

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

    pub(super) fn pos(line: usize, col: usize) -> Pos {
        Pos { line, col }
    }

    pub(super) fn ok(text: &str) -> Node {
        match parse(text) {
            Ok(node) => node,
            Err(errors) => panic!("unexpected errors for {text:?}: {errors:?}"),
        }
    }

    pub(super) fn errs(text: &str) -> Vec<YamlError> {
        match parse(text) {
            Ok(node) => panic!("expected errors for {text:?}, got {node:?}"),
            Err(errors) => errors,
        }
    }

    pub(super) fn json(text: &str) -> (serde_json::Value, PosMap) {
        to_json(&ok(text))
    }

    pub(super) fn messages(errors: &[YamlError]) -> Vec<String> {
        errors.iter().map(ToString::to_string).collect()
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
