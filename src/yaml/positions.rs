//! Where values are: [`Pos`] (1-based line and column, in chars), the [`PosMap`] from JSON
//! pointer to positions that [`to_json`] builds, and [`key_path`], a pointer as messages
//! show it.

use std::collections::HashMap;
use std::fmt;

use saphyr_parser::Marker;

use super::{Node, Value};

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
    pub(super) fn from_marker(mark: Marker) -> Pos {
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
    use crate::yaml::tests::{json, pos};
    use serde_json::json;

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
    fn columns_count_chars_not_bytes() {
        let (_, map) = json("ключ: значение\nä: |\n  x\n");
        assert_eq!(map.value_pos("/ключ"), pos(1, 7));
        assert_eq!(map.value_pos("/ä"), pos(2, 4));
        let (_, map) = json("a: 1\r\nb: 2\r\n");
        assert_eq!(map.key_pos("/b"), pos(2, 1));
        assert_eq!(map.value_pos("/b"), pos(2, 4));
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
}
