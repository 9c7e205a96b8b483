//! A scalar's value from its text, style and tag: the YAML 1.2 core schema for plain
//! scalars, strings for quoted and block ones, and the tag rules of the module's contract.
//! Problems are pushed onto the caller's list and a value is always returned, so parsing
//! goes on.

use saphyr_parser::{ScalarStyle, Tag};

use super::{Pos, Value, YamlError};

/// The handle of the YAML core schema's tags (what `!!` expands to).
const CORE_TAG_PREFIX: &str = "tag:yaml.org,2002:";

/// What a tag asks for.
pub(super) enum TagKind {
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

pub(super) fn unsupported_tag(pos: Pos, shown: &str) -> YamlError {
    YamlError::new(pos, format!("tags are not supported (found `{shown}`)"))
}

/// How a tag is written for humans: `!!int`, `!local`, `!<tag:x>`.
pub(super) fn tag_display(tag: &Tag) -> String {
    if tag.handle == CORE_TAG_PREFIX {
        format!("!!{}", tag.suffix)
    } else if tag.handle == "!" {
        format!("!{}", tag.suffix)
    } else {
        format!("!<{}{}>", tag.handle, tag.suffix)
    }
}

pub(super) fn classify_tag(tag: &Tag) -> TagKind {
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
pub(super) fn resolve_scalar(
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yaml::tests::{errs, json, messages, ok, pos};
    use crate::yaml::{Node, to_json};
    use serde_json::json;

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
}
