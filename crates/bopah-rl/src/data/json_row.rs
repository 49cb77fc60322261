//! One JSON-lines row of an upload, read as a JSON object whose keys are unique and known.
//! `serde_json::Value` keeps the last of two equal keys, so a row `{"state": 1, "state": 99999}`
//! would silently mean state 99999; such a row is refused, naming the key. A key the format
//! does not define is refused too, as in job and act bodies: a misspelt `timeuot` must not pass
//! as "no timeout".

use std::cell::RefCell;
use std::fmt;

use serde::de::{self, DeserializeSeed, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Value};

use super::dataset::{err, malformed, DatasetError};

/// What a line held at the top level.
enum Top {
    Object(Map<String, Value>),
    /// Not an object: "an array", "a number", ...
    Other(&'static str),
}

/// Reads the top level, recording the first repeated key in `duplicate`.
struct TopLevel<'a> {
    duplicate: &'a RefCell<Option<String>>,
}

impl<'de> DeserializeSeed<'de> for TopLevel<'_> {
    type Value = Top;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Top, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for TopLevel<'_> {
    type Value = Top;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a JSON object")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Top, A::Error> {
        let mut object = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if object.contains_key(&key) {
                *self.duplicate.borrow_mut() = Some(key);
                return Err(de::Error::custom("duplicate key"));
            }
            let value: Value = map.next_value()?;
            object.insert(key, value);
        }
        Ok(Top::Object(object))
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Top, A::Error> {
        while seq.next_element::<IgnoredAny>()?.is_some() {}
        Ok(Top::Other("an array"))
    }

    fn visit_bool<E: de::Error>(self, _: bool) -> Result<Top, E> {
        Ok(Top::Other("a boolean"))
    }
    fn visit_i64<E: de::Error>(self, _: i64) -> Result<Top, E> {
        Ok(Top::Other("a number"))
    }
    fn visit_u64<E: de::Error>(self, _: u64) -> Result<Top, E> {
        Ok(Top::Other("a number"))
    }
    fn visit_f64<E: de::Error>(self, _: f64) -> Result<Top, E> {
        Ok(Top::Other("a number"))
    }
    fn visit_str<E: de::Error>(self, _: &str) -> Result<Top, E> {
        Ok(Top::Other("a string"))
    }
    fn visit_unit<E: de::Error>(self) -> Result<Top, E> {
        Ok(Top::Other("null"))
    }
}

/// Parse line `row` (1-based) as a JSON object with unique keys.
pub fn parse_object(line: &str, row: usize) -> Result<Map<String, Value>, DatasetError> {
    let duplicate = RefCell::new(None);
    let mut de = serde_json::Deserializer::from_str(line);
    let parsed = TopLevel { duplicate: &duplicate }
        .deserialize(&mut de)
        .and_then(|top| de.end().map(|()| top));
    match parsed {
        Ok(Top::Object(m)) => Ok(m),
        Ok(Top::Other(kind)) => Err(err(row, "row", format!("expected a JSON object, got {kind}"))),
        Err(e) => match duplicate.into_inner() {
            Some(key) => Err(err(
                row,
                &key,
                format!("the key `{key}` appears twice in the row; give each field once"),
            )),
            None => Err(malformed(row, "row", format!("malformed JSON: {e}"))),
        },
    }
}

/// Refuse a key that is not one of `known`.
pub fn only_known_keys(obj: &Map<String, Value>, row: usize, known: &[&str]) -> Result<(), DatasetError> {
    match obj.keys().find(|k| !known.contains(&k.as_str())) {
        Some(k) => Err(err(
            row,
            k,
            format!("unknown field `{k}` (a row takes {})", known.join(", ")),
        )),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_key_is_named_and_unique_keys_pass() {
        let e = parse_object(r#"{"state": 1, "action": 0, "state": 99999}"#, 3).unwrap_err();
        assert_eq!((e.row, e.field.as_str()), (3, "state"));
        let m = parse_object(r#"{"state": [1, 2], "action": {"a": 1}}"#, 1).unwrap();
        assert_eq!(m["state"], serde_json::json!([1, 2]));
    }

    #[test]
    fn non_objects_and_bad_json_are_told_apart() {
        let e = parse_object("[1, 2]", 2).unwrap_err();
        assert_eq!(e.kind, super::super::dataset::DatasetErrorKind::Invalid);
        assert!(e.message.contains("an array"), "{}", e.message);
        let e = parse_object(r#"{"state": 1"#, 2).unwrap_err();
        assert_eq!(e.kind, super::super::dataset::DatasetErrorKind::Malformed);
        let e = parse_object(r#"{"state": 1} 7"#, 2).unwrap_err();
        assert_eq!(e.kind, super::super::dataset::DatasetErrorKind::Malformed);
    }
}
