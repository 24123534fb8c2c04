use super::*;
use std::path::Path;

#[test]
fn a_missing_library_says_where_it_looked_and_how_to_get_one() {
    let e = Lsl::load(Some(Path::new("/nonexistent/liblsl.so")), Some("/also/not/here.so".into())).unwrap_err();
    let s = e.to_string();
    assert!(s.contains("lsl.library = /nonexistent/liblsl.so") && !s.contains("/also/not/here.so"), "the configured path wins: {s}");
    assert!(s.contains("pip install pylsl==1.18.6") && s.contains("site-packages/pylsl/lib/liblsl.so") && s.contains(LIBLSL_ENV), "{s}");
    let e = Lsl::load(None, Some("/also/not/here.so".into())).unwrap_err().to_string();
    assert!(e.contains("EMG_HAND_LIBLSL=/also/not/here.so"), "{e}");
}

#[test]
fn queries_describe_themselves() {
    let q = LslQuery { name: Some("EMG".into()), stream_type: None, source_id: Some("dev1".into()), hostname: None };
    assert_eq!(q.to_string(), "name \"EMG\" and source_id \"dev1\"");
    assert_eq!(LslQuery::default().to_string(), "no property (name, type or source_id needed)");
}

#[test]
fn errors_name_the_stream_and_both_figures() {
    let e = LslError::ChannelCount { stream: "\"amp\"".into(), found: 16, expected: 8 };
    assert_eq!(e.to_string(), "LSL stream \"amp\" has 16 channels, the model expects 8");
    let e = LslError::SampleRate { stream: "\"amp\"".into(), found: 1000.0, expected: 2000.0 };
    assert_eq!(e.to_string(), "LSL stream \"amp\" has a nominal rate of 1000 samples/s, the model expects 2000");
    assert!(!e.is_transient() && LslError::Lost { stream: "x".into() }.is_transient());
}
