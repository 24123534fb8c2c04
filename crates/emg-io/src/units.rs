//! The units data arrive in, and the one rule every import path applies (`daemon import-csv`,
//! [`crate::session_write`], Python's `write_session`): the units are stated, ADC counts come
//! with their size in mV, and integer samples are counts or microvolts, never mV or V (a
//! recording in whole millivolts is an ADC's counts read as mV). Sessions hold mV.

use std::fmt;

/// What a sample of the input is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InputUnits {
    /// Millivolts (what sessions hold).
    Millivolts,
    /// Microvolts.
    Microvolts,
    /// Volts.
    Volts,
    /// ADC counts of `mv_per_count` millivolts each.
    Counts {
        /// The size of one count, mV.
        mv_per_count: f64,
    },
}

impl InputUnits {
    /// From a unit's name (`mV`, `uV` / `µV`, `V`, `counts`) and, for counts only, the size of
    /// one count in mV. Errors say which names and which scale are taken.
    pub fn parse(name: &str, mv_per_count: Option<f64>) -> Result<Self, String> {
        let units = match name.trim() {
            "mV" => InputUnits::Millivolts,
            "uV" | "\u{b5}V" => InputUnits::Microvolts,
            "V" => InputUnits::Volts,
            "counts" => match mv_per_count {
                Some(s) if s.is_finite() && s > 0.0 => return Ok(InputUnits::Counts { mv_per_count: s }),
                Some(s) => return Err(format!("the size of one count must be a positive number of mV, found {s}")),
                None => return Err("counts need the size of one count in mV (e.g. 0.000195 for a 24-bit ADC of +-1.65 V at gain 1): the data cannot become mV without it".into()),
            },
            other => return Err(format!("{other:?} is not a unit samples are taken in: mV, uV, V or counts")),
        };
        match mv_per_count {
            Some(s) => Err(format!("a scale ({s}) is for counts only: {name} convert to mV by themselves")),
            None => Ok(units),
        }
    }

    /// What one input unit is in mV.
    pub fn scale_to_mv(self) -> f64 {
        match self {
            InputUnits::Millivolts => 1.0,
            InputUnits::Microvolts => 1e-3,
            InputUnits::Volts => 1e3,
            InputUnits::Counts { mv_per_count } => mv_per_count,
        }
    }

    /// The unit's name as [`InputUnits::parse`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            InputUnits::Millivolts => "mV",
            InputUnits::Microvolts => "uV",
            InputUnits::Volts => "V",
            InputUnits::Counts { .. } => "counts",
        }
    }

    /// Whether samples that are all whole numbers fit these units (counts and microvolts;
    /// whole millivolts or volts are counts under the wrong name).
    pub fn takes_integers(self) -> bool {
        matches!(self, InputUnits::Microvolts | InputUnits::Counts { .. })
    }

    /// The refusal for integer data in units that do not take them; `what` names the data.
    pub fn integer_refusal(self, what: &str) -> String {
        format!(
            "{what}: every sample is a whole number, as ADC counts are, but the units are {self}; say counts and the size of one count in mV, or write the values as {} with their fraction",
            self.name()
        )
    }
}

impl fmt::Display for InputUnits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputUnits::Counts { mv_per_count } => write!(f, "counts of {mv_per_count} mV"),
            u => f.write_str(u.name()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_are_stated_and_counts_come_with_their_size() {
        assert_eq!(InputUnits::parse("mV", None), Ok(InputUnits::Millivolts));
        assert_eq!(InputUnits::parse("\u{b5}V", None).map(InputUnits::scale_to_mv), Ok(1e-3));
        assert_eq!(InputUnits::parse("V", None).map(InputUnits::scale_to_mv), Ok(1e3));
        assert_eq!(InputUnits::parse("counts", Some(0.5)).map(InputUnits::scale_to_mv), Ok(0.5));
        assert!(InputUnits::parse("counts", None).unwrap_err().contains("the size of one count in mV"));
        assert!(InputUnits::parse("counts", Some(0.0)).unwrap_err().contains("positive number of mV, found 0"));
        assert!(InputUnits::parse("counts", Some(f64::NAN)).is_err());
        assert!(InputUnits::parse("mV", Some(2.0)).unwrap_err().contains("for counts only"));
        assert!(InputUnits::parse("mv", None).unwrap_err().contains("\"mv\" is not a unit"));
        assert!(InputUnits::Microvolts.takes_integers() && !InputUnits::Millivolts.takes_integers() && !InputUnits::Volts.takes_integers());
    }
}
