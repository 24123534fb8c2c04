//! Settings written as a whole number or `"auto"` (`model.threads`, `window.hop`): one reader and
//! one writer for both, so that the two spell and refuse the same way.

use serde::{Deserializer, Serializer};

/// A setting that is `"auto"` or a whole number.
pub trait AutoOrCount: Sized + Copy {
    /// What the number is, for errors: "a thread count".
    const WHAT: &'static str;
    /// The setting for `n`, or for `"auto"` when `None`.
    fn from_count(n: Option<usize>) -> Self;
    /// The number, or `None` for `"auto"`.
    fn count(self) -> Option<usize>;
}

/// Writes `"auto"` or the number.
pub fn serialize<T: AutoOrCount, Z: Serializer>(v: T, z: Z) -> Result<Z::Ok, Z::Error> {
    match v.count() {
        None => z.serialize_str("auto"),
        Some(n) => z.serialize_u64(n as u64),
    }
}

/// Reads `"auto"` (any case) or a non-negative whole number.
pub fn deserialize<'de, T: AutoOrCount, D: Deserializer<'de>>(d: D) -> Result<T, D::Error> {
    struct V<T>(std::marker::PhantomData<T>);
    impl<T: AutoOrCount> serde::de::Visitor<'_> for V<T> {
        type Value = T;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "{} or \"auto\"", T::WHAT)
        }
        fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<T, E> {
            usize::try_from(n).map(|n| T::from_count(Some(n))).map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(n), &self))
        }
        fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<T, E> {
            usize::try_from(n).map(|n| T::from_count(Some(n))).map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(n), &self))
        }
        fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<T, E> {
            if s.eq_ignore_ascii_case("auto") {
                Ok(T::from_count(None))
            } else {
                Err(E::invalid_value(serde::de::Unexpected::Str(s), &self))
            }
        }
    }
    d.deserialize_any(V(std::marker::PhantomData))
}

/// Parses a command-line value: `auto` or a whole number.
pub fn parse<T: AutoOrCount>(s: &str) -> Result<T, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(T::from_count(None));
    }
    s.parse().map(|n| T::from_count(Some(n))).map_err(|_| format!("expected {} or \"auto\", found {s:?}", T::WHAT))
}
