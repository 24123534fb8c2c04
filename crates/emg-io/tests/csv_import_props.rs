//! Crafted input never panics the CSV reader, the file-name patterns or the session writer: each
//! either works or returns an error that names the file (or argument).

use emg_io::csv::{CsvOptions, CsvSource, TrialPattern};
use emg_io::session_write::{write_session, WriteOptions};
use emg_io::{Source, StreamInfo};
use proptest::prelude::*;

const PATTERN_PARTS: &[&str] = &["{class}", "{gesture}", "{rep}", "{subject}", "{*}", "{", "}", "_", "S", "G", "R", ".csv", "é"];
const NAME_PARTS: &[&str] = &["1", "07", "300", "x", "_", "S", "G", "R", ".csv", "é", "Thumb", "99999999999"];

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn any_text_parses_or_is_refused_naming_the_file(text in "[0-9a-z.,;eE+\\- \\n\\r\"]{0,200}", header in any::<bool>(), decimate in 0usize..4, cols in proptest::option::of(proptest::collection::vec(0usize..6, 0..4))) {
        let opts = CsvOptions { header, decimate, columns: cols, ..CsvOptions::default() };
        match CsvSource::parse(&text, "crafted.csv", &opts, Some(1)) {
            Ok(s) => prop_assert!(s.frames() > 0 && s.info().channels > 0),
            Err(e) => { let m = e.to_string(); prop_assert!(m.starts_with("crafted.csv") || m.starts_with("CSV options"), "{}", m) }
        }
    }

    #[test]
    fn any_pattern_and_name_match_or_not_without_a_panic(pattern in proptest::collection::vec(proptest::sample::select(PATTERN_PARTS), 0..7), name in proptest::collection::vec(proptest::sample::select(NAME_PARTS), 0..9)) {
        let (pattern, name) = (pattern.concat(), name.concat());
        if let Ok(p) = TrialPattern::new(&pattern, &["Thumb", "é"]) {
            let has_class = pattern.contains("{class}") || pattern.contains("{gesture}");
            prop_assert!(has_class, "{}", pattern);
            match p.fields(&name) {
                Ok(Some(t)) => prop_assert_eq!(p.parse(&name), Some((t.class, t.rep))),
                Ok(None) => prop_assert_eq!(p.parse(&name), None),
                Err(e) => prop_assert!(e.to_string().starts_with("field {"), "{}", e),
            }
        }
    }

    #[test]
    fn any_samples_are_written_or_refused_naming_the_argument(v in proptest::collection::vec(prop_oneof![any::<f32>(), Just(f32::NAN), -5.0f32..5.0], 0..60), channels in 0usize..5, labels in proptest::collection::vec(proptest::option::of(0u8..20), 0..30)) {
        let p = std::env::temp_dir().join(format!("emg-io-props-{}.mcap", std::process::id()));
        let info = StreamInfo { channels, sample_rate_hz: 2000.0, units: "mV".into() };
        let opts = WriteOptions { class_names: (0..15).map(|i| format!("g{i}")).collect(), ..WriteOptions::default() };
        match write_session(&p, &info, &v, &labels, None, &opts) {
            Ok(w) => {
                prop_assert_eq!(w.frames as usize, labels.len());
                let s = emg_io::mcap_io::read_session(&p).unwrap();
                let back: Vec<f32> = s.raw().flat_map(|r| r.data.clone()).collect();
                prop_assert_eq!(back, v);
            }
            Err(e) => { let m = e.to_string(); prop_assert!(["data: ", "labels: ", "channels: "].iter().any(|a| m.starts_with(a)), "{}", m) }
        }
    }
}
