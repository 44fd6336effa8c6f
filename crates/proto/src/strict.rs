//! JSON parsing that refuses a repeated key. `serde_json::Value` keeps the last of two equal
//! keys, so `{"v":1,"cmd":"status","cmd":"shutdown"}` would be a shutdown: every message of
//! the protocol is parsed here instead, and an object that names a key twice, at any depth,
//! is an error.
//!
//! A message also holds at most [`MAX_VALUES`] JSON values: a parse tree costs up to 32 bytes
//! a value (`[0,0,...]`: 16 times the text), so a 1 MiB request line could otherwise make a
//! client thread allocate 24 MiB at once, and with the daemon's memory locked
//! (`mlockall`) the C library cannot give it back.

use std::cell::Cell;

use serde::de::{self, DeserializeSeed, Deserializer, MapAccess, SeqAccess, Visitor};
use serde_json::{Map, Number, Value};

/// The most JSON values (numbers, strings, booleans, nulls, arrays and objects, at any depth)
/// one message may hold: the largest request, an inline table of
/// [`crate::table::MAX_INLINE_TABLE_POINTS`] points, holds two values a point and a few more.
pub const MAX_VALUES: usize = 2 * crate::table::MAX_INLINE_TABLE_POINTS + 10_000;

/// A [`Value`] whose objects name each key once, counting its values down from `left`.
struct Strict<'a> {
    left: &'a Cell<usize>,
}

impl<'de> DeserializeSeed<'de> for Strict<'_> {
    type Value = Value;

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        d.deserialize_any(StrictVisitor { left: self.left })
    }
}

struct StrictVisitor<'a> {
    left: &'a Cell<usize>,
}

impl StrictVisitor<'_> {
    /// Counts one value; an error past [`MAX_VALUES`].
    fn take<E: de::Error>(&self) -> Result<(), E> {
        match self.left.get() {
            0 => Err(E::custom(format!(
                "more than {MAX_VALUES} JSON values in one message"
            ))),
            n => {
                self.left.set(n - 1);
                Ok(())
            }
        }
    }
}

impl<'de> Visitor<'de> for StrictVisitor<'_> {
    type Value = Value;

    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E: de::Error>(self, v: bool) -> Result<Value, E> {
        self.take()?;
        Ok(Value::Bool(v))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<Value, E> {
        self.take()?;
        Ok(Value::Number(v.into()))
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<Value, E> {
        self.take()?;
        Ok(Value::Number(v.into()))
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<Value, E> {
        self.take()?;
        Number::from_f64(v)
            .map(Value::Number)
            .ok_or_else(|| E::custom("a number that is not finite"))
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<Value, E> {
        self.take()?;
        Ok(Value::String(v.to_owned()))
    }

    fn visit_string<E: de::Error>(self, v: String) -> Result<Value, E> {
        self.take()?;
        Ok(Value::String(v))
    }

    fn visit_unit<E: de::Error>(self) -> Result<Value, E> {
        self.take()?;
        Ok(Value::Null)
    }

    fn visit_none<E: de::Error>(self) -> Result<Value, E> {
        self.take()?;
        Ok(Value::Null)
    }

    fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Value, D::Error> {
        Strict { left: self.left }.deserialize(d)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Value, A::Error> {
        self.take()?;
        let mut out = Vec::new();
        while let Some(v) = seq.next_element_seed(Strict { left: self.left })? {
            out.push(v);
        }
        Ok(Value::Array(out))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Value, A::Error> {
        self.take()?;
        let mut out = Map::new();
        while let Some(key) = map.next_key::<String>()? {
            if out.contains_key(&key) {
                let shown: String = key.chars().take(40).collect();
                return Err(de::Error::custom(format!(
                    "duplicate key '{shown}': an object names each key once"
                )));
            }
            let v = map.next_value_seed(Strict { left: self.left })?;
            out.insert(key, v);
        }
        Ok(Value::Object(out))
    }
}

/// Parses one JSON text, refusing an object that repeats a key (at any depth) and a text of
/// more than [`MAX_VALUES`] values (the parse stops there: at most that many are built).
pub fn from_str(text: &str) -> Result<Value, serde_json::Error> {
    let left = Cell::new(MAX_VALUES);
    let mut de = serde_json::Deserializer::from_str(text);
    let v = Strict { left: &left }.deserialize(&mut de)?;
    de.end()?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_keys_are_refused_at_any_depth() {
        assert!(from_str(r#"{"a":1,"a":2}"#).is_err());
        assert!(from_str(r#"{"a":{"b":1,"b":1}}"#).is_err());
        assert!(from_str(r#"[{"a":1},{"a":1,"c":[{"d":0,"d":0}]}]"#).is_err());
        let e = from_str(r#"{"v":1,"cmd":"status","cmd":"shutdown"}"#).unwrap_err();
        assert!(e.to_string().contains("duplicate key 'cmd'"), "{e}");
        let v = from_str(r#"{"a":[1,-2,3.5,"x",null,true],"b":{"a":1}}"#).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"a":[1,-2,3.5,"x",null,true],"b":{"a":1}})
        );
        assert!(from_str("{} x").is_err(), "trailing characters");
    }

    /// Issue 13, defect 1: a 1 MiB request of `[0,0,...]` made each client thread build a
    /// 24 MiB parse tree, which the locked daemon kept (835 MB after 32 such clients).
    #[test]
    fn a_message_of_more_than_max_values_is_refused_while_parsing() {
        let most = format!("[{}]", vec!["0"; MAX_VALUES - 1].join(","));
        assert_eq!(
            from_str(&most).unwrap().as_array().unwrap().len(),
            MAX_VALUES - 1
        );
        let one_more = format!("[{}]", vec!["0"; MAX_VALUES].join(","));
        let e = from_str(&one_more).unwrap_err().to_string();
        assert!(
            e.contains("more than 50000 JSON values in one message"),
            "{e}"
        );
        let nested = format!(
            r#"{{"a":[{}],"b":{{"c":"x"}}}}"#,
            vec!["[]"; MAX_VALUES].join(",")
        );
        assert!(from_str(&nested).is_err());
    }
}
