//! Where in the TOML text a field is: lines and field names for errors, and tidy generated text.

use serde::de::{DeserializeOwned, DeserializeSeed, Error as _, IgnoredAny, MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

/// `address = 16` -> `address = 0x10`; `0.019999999552965164` (an f32 widened) -> `0.02`.
pub(super) fn tidy_line(line: &str) -> String {
    let Some((key, value)) = line.split_once(" = ") else { return line.to_string() };
    if value.contains('"') {
        return line.to_string();
    }
    let hex = matches!(key.trim(), "address" | "addresses");
    let fix = |tok: &str| -> String {
        if hex {
            if let Ok(v) = tok.parse::<u8>() {
                return format!("0x{v:02x}");
            }
        }
        if tok.contains('.') {
            if let Ok(v) = tok.parse::<f64>() {
                let f = v as f32;
                if f64::from(f) == v {
                    return format!("{f:?}");
                }
            }
        }
        tok.to_string()
    };
    let mut out = String::new();
    let mut tok = String::new();
    for ch in value.chars() {
        if ch.is_ascii_alphanumeric() || matches!(ch, '.' | '-' | '+' | '_') {
            tok.push(ch);
        } else {
            out.push_str(&fix(&tok));
            tok.clear();
            out.push(ch);
        }
    }
    out.push_str(&fix(&tok));
    format!("{key} = {out}")
}

/// A fixed-size array from a TOML array of exactly `N` values. serde's own `[T; N]` takes the
/// first `N` values and ignores the rest, so `hold_s = [3.0, 6.0, "junk"]` would load.
pub(super) fn exactly<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: Deserializer<'de>,
    T: DeserializeOwned,
{
    let values = Vec::<toml::Value>::deserialize(d)?;
    if values.len() != N {
        return Err(D::Error::custom(format!("expected {N} values, found {}", values.len())));
    }
    let parsed = values.into_iter().enumerate().map(|(i, v)| T::deserialize(v).map_err(|e| D::Error::custom(format!("value {i}: {}", e.message())))).collect::<Result<Vec<T>, D::Error>>()?;
    parsed.try_into().map_err(|_| D::Error::custom(format!("expected {N} values")))
}

/// The dotted name of the field whose value holds byte `at` of `text` (a parse error that points
/// at a value: a wrong type, a wrong length, an integer out of its type's range); `None` when
/// `at` is not inside a value (a syntax error, an unknown key).
pub(super) fn field_at(text: &str, at: usize) -> Option<String> {
    let shape: toml::Table = toml::from_str(text).ok()?;
    let mut found = None;
    FieldFinder { shape: &shape, prefix: String::new(), at, found: &mut found }.deserialize(toml::Deserializer::new(text)).ok()?;
    found
}

/// Walks a document: tables (as `shape`, the same document untyped, says) are entered, every
/// other value is read with its span.
struct FieldFinder<'a> {
    shape: &'a toml::Table,
    prefix: String,
    at: usize,
    found: &'a mut Option<String>,
}

impl<'de> DeserializeSeed<'de> for FieldFinder<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for FieldFinder<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a table")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let FieldFinder { shape, prefix, at, found } = self;
        while let Some(key) = map.next_key::<String>()? {
            let path = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
            match shape.get(&key) {
                Some(toml::Value::Table(inner)) => map.next_value_seed(FieldFinder { shape: inner, prefix: path, at, found: &mut *found })?,
                _ => {
                    let v: toml::Spanned<IgnoredAny> = map.next_value()?;
                    if v.span().contains(&at) {
                        *found = Some(path);
                    }
                }
            }
        }
        Ok(())
    }
}
