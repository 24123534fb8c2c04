//! What a session says about its stream: channels and rate (from its raw chunks), units and the
//! class names its labels index (from its `session` metadata), so that every consumer checks
//! one description against its model before it reads a window.
//!
//! Every writer of this project stores `class_names` and `units` (sessions hold mV); a session
//! written before they did has neither, and reads as mV with unnamed classes.

use crate::mcap_io::Session;

/// A session's stream, as it describes itself.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionDesc {
    /// Channels per frame.
    pub channels: usize,
    /// Frames per second.
    pub sample_rate_hz: f64,
    /// The samples' units (`mV` in every session this project writes).
    pub units: String,
    /// The gesture names its labels index, in order; `None` for a session that does not say.
    pub class_names: Option<Vec<String>>,
}

/// A session that cannot describe its stream.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescError {
    /// No raw EMG to take the shape from.
    #[error("no raw EMG (/emg/raw)")]
    NoRaw,
    /// Two raw chunks of different shapes.
    #[error("the raw chunk at sample {seq} has {channels} channels at {rate} Hz, the first has {first_channels} at {first_rate} Hz")]
    Mixed {
        /// Where.
        seq: u64,
        /// Its channels.
        channels: u32,
        /// Its rate.
        rate: f64,
        /// The first chunk's channels.
        first_channels: u32,
        /// The first chunk's rate.
        first_rate: f64,
    },
    /// A metadata entry that is not what it must be.
    #[error("metadata session.{field}: {reason}")]
    Metadata {
        /// The entry.
        field: &'static str,
        /// What is wrong, with the value.
        reason: String,
    },
}

/// Units every session holds: the recorder and the writers convert to them.
pub const SESSION_UNITS: &str = "mV";

impl SessionDesc {
    /// Reads the description of `s`.
    pub fn of(s: &Session) -> Result<Self, DescError> {
        let first = s.raw().next().ok_or(DescError::NoRaw)?;
        if let Some(r) = s.raw().find(|r| (r.channels, r.sample_rate_hz) != (first.channels, first.sample_rate_hz)) {
            return Err(DescError::Mixed { seq: r.seq, channels: r.channels, rate: r.sample_rate_hz, first_channels: first.channels, first_rate: first.sample_rate_hz });
        }
        let meta = s.metadata.get("session");
        let units = match meta.and_then(|m| m.get("units")) {
            Some(u) if u == SESSION_UNITS => u.clone(),
            Some(u) => return Err(DescError::Metadata { field: "units", reason: format!("{u:?}: sessions hold {SESSION_UNITS}") }),
            None => SESSION_UNITS.to_string(),
        };
        let class_names = match meta.and_then(|m| m.get("class_names")) {
            None => None,
            Some(j) => {
                let names: Vec<String> = serde_json::from_str(j).map_err(|e| DescError::Metadata { field: "class_names", reason: format!("not a JSON list of names: {e}") })?;
                if names.is_empty() || names.len() > 256 || names.iter().any(|n| n.trim().is_empty()) {
                    return Err(DescError::Metadata { field: "class_names", reason: format!("1 to 256 non-empty names, found {names:?}") });
                }
                Some(names)
            }
        };
        Ok(SessionDesc { channels: first.channels as usize, sample_rate_hz: first.sample_rate_hz, units, class_names })
    }
}

/// The first difference between the classes a session names and a model's, both in order:
/// `None` when they agree. The text names `what` (the session) and `other` (the model).
pub fn class_difference(session: &[String], model: &[String], what: &str, other: &str) -> Option<String> {
    if let Some((i, (a, b))) = session.iter().zip(model).enumerate().find(|(_, (a, b))| a.trim() != b.trim()) {
        return Some(format!("class {i} is {:?} in {what}, {:?} in {other}", a.trim(), b.trim()));
    }
    (session.len() != model.len()).then(|| format!("{what} names {} classes ({}), {other} has {} ({})", session.len(), session.join(", "), model.len(), model.join(", ")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(s: &[&str]) -> Vec<String> {
        s.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_first_difference_is_named_with_both_sides() {
        assert_eq!(class_difference(&names(&["Rest", "Fist"]), &names(&["Rest", " Fist "]), "s", "m"), None);
        assert_eq!(class_difference(&names(&["Rest", "Fist"]), &names(&["Rest", "Thumb"]), "s.mcap", "the model m"), Some("class 1 is \"Fist\" in s.mcap, \"Thumb\" in the model m".into()));
        let e = class_difference(&names(&["Rest"]), &names(&["Rest", "Thumb"]), "s.mcap", "the model m").unwrap();
        assert_eq!(e, "s.mcap names 1 classes (Rest), the model m has 2 (Rest, Thumb)");
    }
}
