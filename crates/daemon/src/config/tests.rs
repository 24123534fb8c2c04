use super::*;

#[test]
fn generated_defaults_parse_back() {
    let text = Config::generate();
    assert_eq!(Config::parse(&text, "gen.toml").unwrap(), Config::default());
    assert!(text.contains("address = 0x10\n") && text.contains("addresses = [0x48, 0x49, 0x4a, 0x4b, 0x4c]"), "{text}");
    assert!(text.contains("saturation_fraction = 0.02\n"), "{text}");
    // No path of the build tree: the file works for a binary that was moved or installed.
    let build_tree = env!("CARGO_MANIFEST_DIR").trim_end_matches("/crates/daemon");
    assert!(!text.contains(build_tree), "{text}");
    assert!(text.contains("[model]\n# path = \"models/table1-sim.safetensors\""), "{text}");
}

#[test]
fn errors_name_file_line_and_field() {
    let e = Config::parse("[window]\nhop = 20\nlength = 5\n", "d.toml").unwrap_err().to_string();
    assert!(e.starts_with("d.toml:3: unknown field `length`"), "{e}");
    let e = Config::parse("[voter]\nfifo = 4\n", "d.toml").unwrap_err().to_string();
    assert_eq!(e, "d.toml: field `voter.fifo`: must be an odd number >= 1, found 4");
    let e = Config::parse("[safety]\nsafe_state = \"drop\"\n", "d.toml").unwrap_err().to_string();
    assert!(e.contains("field `safety.safe_state`"), "{e}");
    let e = Config::parse("[window]\nhop = \"fast\"\n", "d.toml").unwrap_err().to_string();
    assert_eq!(e, "d.toml:2: field `window.hop`: invalid value: string \"fast\", expected a hop in samples or \"auto\"");
}

#[test]
fn i2c_hand_settings_are_checked() {
    let ok = Config::parse("[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-3\"\n[hal.dac]\naddress = 0x12\nchannels = [\"H\", \"G\", \"F\", \"E\", \"D\"]\n", "h.toml").unwrap();
    assert_eq!((ok.hal.bus.to_string(), ok.hal.dac.address, ok.hal.dac.channels[0]), ("/dev/i2c-3".to_string(), 0x12, DacChannel::H));
    let err = |t: &str| Config::parse(&format!("[hal]\nkind = \"i2c\"\n{t}"), "h.toml").unwrap_err().to_string();
    assert_eq!(
        err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"Q\"]\n"),
        "h.toml:4: field `hal.dac.channels`: value 4: unknown variant `Q`, expected one of `A`, `B`, `C`, `D`, `E`, `F`, `G`, `H`"
    );
    assert!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"A\"]\n").contains("field `hal.dac.channels`"));
    assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B, 0x10]\n"), "h.toml: field `hal.flex.addresses`: value 4: address 0x10 is hal.dac.address too");
    assert_eq!(err("[hal.dac]\naddress = 0x7f\n"), "h.toml: field `hal.dac.address`: 0x7f is not a 7-bit device address (0x08..=0x77)");
    assert!(err("[hal.dac]\nfull_scale_volts = 5.0\n").contains("field `hal.dac`: DAC range: full scale 5 V"));
    assert!(err("[hal.flex]\nrelaxed_mv = [200.0, 200.0, 1800.0, 200.0, 200.0]\n").contains("field `hal.flex`: board configuration: finger 2 flex calibration"));
    assert!(err("[hal.dac]\naddress = 300\n").starts_with("h.toml:4:"), "u8 range is a parse error with its line");
    let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x41]\n", "s.toml").unwrap_err().to_string();
    assert_eq!(e, "s.toml: field `source.i2c.addresses`: values 1 and 7 are both address 0x41");
    let e = Config::parse("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x10]\n[hal]\nkind = \"i2c\"\n", "s.toml").unwrap_err().to_string();
    assert_eq!(e, "s.toml: field `source.i2c.addresses`: value 7: address 0x10 is hal.dac.address too, on the same bus /dev/i2c-1", "the DAC on the same bus");
    let e = Config::parse("[hal]\nkind = \"can\"\n", "h.toml").unwrap_err().to_string();
    assert_eq!(e, "h.toml:2: field `hal.kind`: unknown variant `can`, expected `sim` or `i2c`");
}

fn err(text: &str) -> String {
    Config::parse(text, "c.toml").unwrap_err().to_string()
}

#[test]
fn arrays_of_the_wrong_length_are_refused() {
    // serde's [T; N] took the first N values and dropped the rest.
    assert_eq!(err("[source]\nhold_s = [3.0, 6.0, 7.0, \"junk\", {a = 1}]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 5");
    assert_eq!(err("[source]\nhold_s = [3.0]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 1");
    assert_eq!(err("[source]\nhold_s = []\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 0");
    let ten = "[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47, 0x40, 0x41]\n";
    assert_eq!(err(ten), "c.toml:2: field `source.i2c.addresses`: expected 8 values, found 10");
    assert_eq!(err(&format!("[source]\nkind = \"i2c\"\n{ten}")), "c.toml:4: field `source.i2c.addresses`: expected 8 values, found 10");
    assert_eq!(err("[hal.dac]\nchannels = [\"A\", \"B\", \"C\", \"D\", \"E\", \"F\"]\n"), "c.toml:2: field `hal.dac.channels`: expected 5 values, found 6");
    assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B]\n"), "c.toml:2: field `hal.flex.addresses`: expected 5 values, found 4");
    assert_eq!(err("[hal.flex]\nrelaxed_mv = [200.0, 200.0, 200.0, 200.0, 200.0, 200.0]\n"), "c.toml:2: field `hal.flex.relaxed_mv`: expected 5 values, found 6");
    assert_eq!(err("[hal.flex]\ncontracted_mv = [1800.0]\n"), "c.toml:2: field `hal.flex.contracted_mv`: expected 5 values, found 1");
    // A multi-line array: the line where it starts.
    assert_eq!(err("[source]\nhold_s = [\n  3.0,\n  6.0,\n  7.0,\n]\n"), "c.toml:2: field `source.hold_s`: expected 2 values, found 3");
    // The right length with a bad value names the value.
    assert_eq!(err("[source]\nhold_s = [3.0, \"x\"]\n"), "c.toml:2: field `source.hold_s`: value 1: invalid type: string \"x\", expected f64");
    assert_eq!(err("[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x4B, 300]\n"), "c.toml:2: field `hal.flex.addresses`: value 4: invalid value: integer `300`, expected u8");
    assert_eq!(err("[source]\nhold_s = 3.0\n"), "c.toml:2: field `source.hold_s`: invalid type: floating point `3.0`, expected a sequence");
    // The right length still loads, integers as floats too.
    let ok = Config::parse("[source]\nhold_s = [1, 2.5]\n[hal.flex]\nrelaxed_mv = [100.0, 110.0, 120.0, 130.0, 140.0]\n", "c.toml").unwrap();
    assert_eq!((ok.source.hold_s, ok.hal.flex.relaxed_mv[4]), ([1.0, 2.5], 140.0));
}

#[test]
fn non_finite_numbers_are_refused() {
    assert_eq!(err("[safety]\nrail_mv = 1e39\n"), "c.toml: field `safety.rail_mv`: must be a finite number, found inf (single precision: |x| < 3.4e38)");
    assert_eq!(err("[safety]\nrail_mv = -1e39\n"), "c.toml: field `safety.rail_mv`: must be a finite number, found -inf (single precision: |x| < 3.4e38)");
    assert_eq!(err("[source]\nhold_s = [3.0, inf]\n"), "c.toml: field `source.hold_s`: value 1: must be a finite number, found inf");
    assert_eq!(err("[hal.flex]\ncontracted_mv = [1800.0, 1800.0, nan, 1800.0, 1800.0]\n"), "c.toml: field `hal.flex.contracted_mv`: value 2: must be a finite number, found NaN");
    // Every floating-point field, whether its board is in use or not.
    // (table, key, single precision): 1e39 overflows an f32 (an f64 that overflows, 1e309,
    // is a TOML syntax error already).
    let fields = [
        ("source", "rest_s", false),
        ("source.i2c", "front_end_gain", true),
        ("voter", "reject_below", true),
        ("limiter", "max_rate", true),
        ("limiter", "max_accel", true),
        ("safety", "watchdog_ms", false),
        ("safety", "flat_uv", true),
        ("safety", "saturation_fraction", true),
        ("safety", "rail_mv", true),
        ("hal", "period_ms", false),
        ("hal.dac", "vref_volts", true),
        ("hal.dac", "full_scale_volts", true),
        ("hal.flex", "tolerance", true),
    ];
    for (table, key, single) in fields {
        if !single {
            assert_eq!(err(&format!("[{table}]\n{key} = 1e309\n")), "c.toml:2: invalid floating-point number");
        }
        for v in ["inf", "-inf", "nan", "+nan", "-nan", if single { "1e39" } else { "-inf" }] {
            let e = err(&format!("[{table}]\n{key} = {v}\n"));
            assert!(e.starts_with(&format!("c.toml: field `{table}.{key}`: must be a finite number, found ")), "{table}.{key} = {v}: {e}");
        }
    }
    for key in ["relaxed_mv", "contracted_mv"] {
        let e = err(&format!("[hal.flex]\n{key} = [200.0, 200.0, 200.0, 200.0, 1e39]\n"));
        assert!(e.starts_with(&format!("c.toml: field `hal.flex.{key}`: value 4: must be a finite number, found inf")), "{e}");
    }
    assert!(err("[source]\nhold_s = [nan, 6.0]\n").starts_with("c.toml: field `source.hold_s`: value 0: must be a finite"));
    // The largest single-precision value is still a number (refused as a rail, not as NaN).
    assert!(err("[safety]\nrail_mv = 3.4e38\n").starts_with("c.toml: field `safety.rail_mv`: must be in [0.5, 100] mV"));
}

#[test]
fn duplicate_addresses_name_both_indices() {
    for kind in ["sim", "i2c"] {
        let e = err(&format!("[source]\nkind = \"{kind}\"\n[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x42, 0x46, 0x47]\n"));
        assert_eq!(e, "c.toml: field `source.i2c.addresses`: values 2 and 5 are both address 0x42");
        let e = err(&format!("[hal]\nkind = \"{kind}\"\n[hal.flex]\naddresses = [0x48, 0x49, 0x4A, 0x49, 0x4C]\n"));
        assert_eq!(e, "c.toml: field `hal.flex.addresses`: values 1 and 3 are both address 0x49");
    }
    assert_eq!(err("[source.i2c]\naddresses = [0x40, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x78]\n"), "c.toml: field `source.i2c.addresses`: value 7: 0x78 is not a 7-bit device address (0x08..=0x77)");
    // The EMG board and the hand on one bus.
    let e = err("[source]\nkind = \"i2c\"\n[source.i2c]\naddresses = [0x48, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47]\n[hal]\nkind = \"i2c\"\n");
    assert_eq!(e, "c.toml: field `source.i2c.addresses`: value 0: address 0x48 is hal.flex.addresses value 0 too, on the same bus /dev/i2c-1");
    // On separate buses the same addresses are fine.
    let ok = "[source]\nkind = \"i2c\"\n[source.i2c]\nbus = \"/dev/i2c-2\"\naddresses = [0x48, 0x41, 0x42, 0x43, 0x44, 0x45, 0x46, 0x47]\n[hal]\nkind = \"i2c\"\n";
    assert!(Config::parse(ok, "c.toml").is_ok());
}

#[test]
fn engine_threads_are_a_count_or_auto() {
    let threads = |t: &str| Config::parse(&format!("[model]\nthreads = {t}\n"), "c.toml").map(|c| c.model.threads);
    assert_eq!(Config::default().model.threads, Threads::Auto);
    assert_eq!(threads("\"auto\"").unwrap(), Threads::Auto);
    assert_eq!(threads("2").unwrap(), Threads::Count(2));
    assert_eq!(err("[model]\nthreads = \"two\"\n"), "c.toml:2: field `model.threads`: invalid value: string \"two\", expected a thread count or \"auto\"");
    assert_eq!(err("[model]\nthreads = -1\n"), "c.toml:2: field `model.threads`: invalid value: integer `-1`, expected a thread count or \"auto\"");
    assert_eq!(err("[model]\nthreads = 0\n"), "c.toml: field `model.threads`: must be in 1..=64 or \"auto\", found 0");
    // Written back as read (the recording's metadata holds the configuration).
    for t in [Threads::Auto, Threads::Count(3)] {
        let mut c = Config::default();
        c.model.threads = t;
        assert_eq!(Config::parse(&toml::to_string(&c).unwrap(), "c.toml").unwrap().model.threads, t);
    }
    // One thread on AMX, two elsewhere, never more than the CPUs; a count is kept.
    assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::AmxBf16, 2), 1);
    assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Avx512F32, 2), 2);
    assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Avx512F32, 16), 2);
    assert_eq!(Threads::Auto.resolve(emg_cnn::Kernel::Faer, 1), 1);
    assert_eq!(Threads::Count(3).resolve(emg_cnn::Kernel::AmxBf16, 2), 3);
    assert_eq!("auto".parse::<Threads>(), Ok(Threads::Auto));
    assert!("2x".parse::<Threads>().unwrap_err().contains("\"2x\""));
}

#[test]
fn sizes_and_durations_are_bounded() {
    // This one was accepted and made the decision stage panic ("capacity overflow").
    assert_eq!(err("[voter]\nfifo = 9223372036854775807\n"), "c.toml: field `voter.fifo`: must be at most 1001, found 9223372036854775807");
    assert_eq!(err("[voter]\nfifo = 1003\n"), "c.toml: field `voter.fifo`: must be at most 1001, found 1003");
    assert_eq!(Config::parse("[voter]\nfifo = 1001\n", "c.toml").unwrap().voter.fifo, MAX_FIFO);
    assert!(aggregator::Voter::new(aggregator::FifoSize::new(MAX_FIFO).unwrap(), 15).is_ok());
    assert_eq!(err("[voter]\nfifo = -1\n"), "c.toml:2: field `voter.fifo`: invalid value: integer `-1`, expected usize");
    assert_eq!(err("[window]\nhop = 2001\n"), "c.toml: field `window.hop`: must be in 1..=2000 samples or \"auto\", found 2001");
    assert_eq!(err("[model]\nthreads = 65\n"), "c.toml: field `model.threads`: must be in 1..=64 or \"auto\", found 65");
    for p in ["0.5", "0", "-5.0", "100.5", "1e300"] {
        assert!(err(&format!("[hal]\nperiod_ms = {p}\n")).starts_with("c.toml: field `hal.period_ms`: must be in [1, 100] ms"), "{p}");
    }
    for w in ["-1.0", "1000.5", "1e300"] {
        assert!(err(&format!("[safety]\nwatchdog_ms = {w}\n")).starts_with("c.toml: field `safety.watchdog_ms`: must be in [0, 1000]"), "{w}");
    }
    assert_eq!(err("[source]\nhold_s = [1.0, 1e9]\n"), "c.toml: field `source.hold_s`: needs 0 < min <= max <= 3600 s, found [1, 1000000000]");
    assert_eq!(err("[source]\nrest_s = 1e9\n"), "c.toml: field `source.rest_s`: must be in [0, 3600] s, found 1000000000");
    assert_eq!(err("[realtime]\ncpus = [0, 1024]\n"), "c.toml: field `realtime.cpus`: value 1: CPU 1024 is out of range (0..1024)");
    // Values at which a safety check can never fire are refused, not taken as "off".
    for v in ["-1.0", "0.0", "0.01", "50.5", "4999.9", "5000.0"] {
        assert!(err(&format!("[safety]\nflat_uv = {v}\n")).starts_with("c.toml: field `safety.flat_uv`: must be in [0.1, 50] uV"), "{v}");
    }
    // A rail no front end reaches (saturation never fires) or below EMG itself (always).
    for v in ["3e38", "100.5", "0.0002", "0.4", "0.0", "-1.0"] {
        assert!(err(&format!("[safety]\nrail_mv = {v}\n")).starts_with("c.toml: field `safety.rail_mv`: must be in [0.5, 100] mV"), "{v}");
    }
    Config::parse("[safety]\nrail_mv = 0.5\nflat_uv = 50.0\n", "c.toml").unwrap();
    for (v, shown) in [("1.0", "1"), ("0.9999", "0.9999")] {
        assert!(err(&format!("[safety]\nsaturation_fraction = {v}\n")).starts_with(&format!("c.toml: field `safety.saturation_fraction`: must be in (0, 0.5], found {shown} ")), "{v}");
    }
    assert!(err("[limiter]\nmax_rate = 1e9\n").starts_with("c.toml: field `limiter.max_rate`: must be below 200 strokes/s (1000 / hal.period_ms), found 1000000000"));
    assert!(err("[limiter]\nmax_rate = 20.0\n[hal]\nperiod_ms = 100.0\n").starts_with("c.toml: field `limiter.max_rate`: must be below 10 strokes/s"));
    assert!(err("[limiter]\nmax_accel = 1e6\n").starts_with("c.toml: field `limiter.max_accel`: must be below 800 strokes/s^2"));
    // The ends too: one full stroke, or full speed from rest, in exactly one period. (The
    // default acceleration is that end at a 100 ms period.)
    assert!(err("[limiter]\nmax_rate = 200.0\n").starts_with("c.toml: field `limiter.max_rate`: must be below 200"));
    assert!(err("[hal]\nperiod_ms = 100.0\n").starts_with("c.toml: field `limiter.max_accel`: must be below 40 strokes/s^2"));
    Config::parse("[limiter]\nmax_rate = 199.0\nmax_accel = 39000.0\n", "c.toml").unwrap();
    // Every accepted duration converts.
    let c = Config::parse("[safety]\nwatchdog_ms = 1000.0\n[hal]\nperiod_ms = 100.0\n[limiter]\nmax_accel = 20.0\n", "c.toml").unwrap();
    assert_eq!((c.watchdog(2000.0), std::time::Duration::from_secs_f64(c.hal.period_ms / 1000.0)), (std::time::Duration::from_secs(1), std::time::Duration::from_millis(100)));
    let c = Config::parse("[window]\nhop = 2000\n", "c.toml").unwrap();
    assert_eq!(c.watchdog(2000.0), std::time::Duration::from_millis(2005));
    assert_eq!(c.watchdog(200.0), std::time::Duration::from_millis(20_005), "an armband at 200 Hz: a hop of 2000 samples is 10 s");
}

#[test]
fn the_automatic_watchdog_follows_an_engine_that_cannot_keep_up_and_a_set_one_wins() {
    let ms = std::time::Duration::from_millis;
    let near = |d: std::time::Duration, want_ms: f64| (d.as_secs_f64() * 1e3 - want_ms).abs() < 1e-6;
    let c = Config::default(); // a 10 ms hop at 2000 samples/s
    assert!(near(c.watchdog_for(2000.0, ms(2)), 25.0), "an engine that keeps up: two hops + 5 ms");
    assert_eq!(c.watchdog_for(2000.0, std::time::Duration::ZERO), c.watchdog(2000.0));
    // 12 ms a window in a tight loop: commands about every 36 ms in the daemon; two of those + 5.
    let w = c.watchdog_for(2000.0, ms(12));
    assert!(near(w, 77.0), "{w:?}");
    assert!(near(c.watchdog_for(2000.0, ms(400)), 250.0), "a busy start-up does not stretch it past 250 ms");
    let slow = Config::parse("[window]\nhop = 2000\n", "c.toml").unwrap();
    assert!(near(slow.watchdog_for(2000.0, ms(900)), 2005.0), "never below two hops + 5 ms");
    let set = Config::parse("[safety]\nwatchdog_ms = 30.0\n", "c.toml").unwrap();
    assert!(near(set.watchdog_for(2000.0, ms(12)), 30.0), "a configured watchdog is kept");
}

/// A set watchdog below two hops trips between healthy commands (0.001 ms held the hand in
/// its watchdog state 97 % of the time; 99 ms at a 100 ms hop flapped): refused at start,
/// naming the field and the range that works at this rate.
#[test]
fn a_watchdog_shorter_than_two_hops_is_refused_for_the_stream_s_rate() {
    let at = |toml: &str| Config::parse(toml, "c.toml").unwrap().validate_for_rate(2000.0, "c.toml").map_err(|e| e.to_string());
    let e = at("[safety]\nwatchdog_ms = 0.001\n").unwrap_err();
    assert!(e.starts_with("c.toml: field `safety.watchdog_ms`: must be 0 (automatic) or in [20, 1000] ms, found 0.001"), "{e}");
    let e = at("[window]\nhop = 200\n[safety]\nwatchdog_ms = 99.0\n").unwrap_err();
    assert!(e.contains("in [200, 1000] ms, found 99"), "{e}");
    assert!(at("[window]\nhop = 200\n[safety]\nwatchdog_ms = 200.0\n").is_ok());
    assert!(at("").is_ok(), "the automatic watchdog");
}

#[test]
fn watchdog_of_an_unchecked_config_does_not_panic() {
    for w in [f64::INFINITY, f64::NAN, -1.0, 1e300, f64::MAX] {
        let mut c = Config::default();
        c.safety.watchdog_ms = w;
        assert!(c.validate("x").is_err(), "{w}");
        assert!(c.watchdog(2000.0) <= std::time::Duration::from_secs(1 << 62), "{w}");
    }
}

#[test]
fn lsl_settings_are_checked() {
    let ok = Config::parse("[source]\nkind = \"lsl\"\n[source.lsl]\nname = \"EMG amp\"\ntype = \"EMG\"\n[lsl]\nlibrary = \"/opt/liblsl.so\"\noutlets = [\"vote\", \"command\"]\n", "l.toml").unwrap();
    assert_eq!((ok.source.kind, ok.source.lsl.name.as_deref(), ok.source.lsl.stream_type.as_deref()), (SourceKind::Lsl, Some("EMG amp"), Some("EMG")));
    assert_eq!(ok.lsl.outlets, vec![LslOutlet::Vote, LslOutlet::Command]);
    assert_eq!(Config::parse(&Config::generate(), "g.toml").unwrap().lsl, LslConfig::default(), "the defaults round-trip");
    assert_eq!(err("[source]\nkind = \"lsl\"\n"), "c.toml: field `source.lsl`: needs at least one of name, type and source_id to find the stream");
    assert_eq!(err("[source.lsl]\nname = \"\"\n"), "c.toml: field `source.lsl.name`: must not be empty (leave it out to match any)");
    assert_eq!(err("[source.lsl]\ntype = \"E'G\"\n"), "c.toml: field `source.lsl.type`: \"E'G\": '\\'' cannot be part of an LSL query");
    assert_eq!(err("[source.lsl]\ngap_ms = 0.1\n"), "c.toml: field `source.lsl.gap_ms`: must be in [1, 1000] ms, found 0.1");
    assert_eq!(err("[source.lsl]\nresolve_timeout_s = 0\n"), "c.toml: field `source.lsl.resolve_timeout_s`: must be in (0, 600] s, found 0");
    assert_eq!(err("[source.lsl]\nmax_rate_error = 0.9\n"), "c.toml: field `source.lsl.max_rate_error`: must be in (0, 0.5], found 0.9");
    assert_eq!(err("[source.lsl]\nscale = 0.0\n"), "c.toml: field `source.lsl.scale`: must not be 0");
    assert_eq!(err("[source.lsl]\nscale = inf\n"), "c.toml: field `source.lsl.scale`: must be a finite number, found inf (single precision: |x| < 3.4e38)");
    assert_eq!(err("[source.lsl]\nstream = \"x\"\n"), "c.toml:2: unknown field `stream`, expected one of `name`, `type`, `source_id`, `resolve_timeout_s`, `gap_ms`, `max_rate_error`, `scale`");
    assert_eq!(err("[lsl]\noutlets = [\"vote\", \"votes\"]\n"), "c.toml:2: field `lsl.outlets`: unknown variant `votes`, expected one of `prediction`, `vote`, `command`");
    assert_eq!(err("[lsl]\noutlets = [\"vote\", \"command\", \"vote\"]\n"), "c.toml: field `lsl.outlets`: values 0 and 2 are both \"vote\"");
    assert_eq!(err("[lsl]\nlibrary = \"\"\n"), "c.toml: field `lsl.library`: must name a liblsl file (leave it out to search the usual places)");
}

#[test]
fn type_errors_name_the_field() {
    assert_eq!(err("[model]\nthreads = 2.5\n"), "c.toml:2: field `model.threads`: invalid type: floating point `2.5`, expected a thread count or \"auto\"");
    assert_eq!(err("[hal]\ndac = { address = 300 }\n"), "c.toml:2: field `hal.dac.address`: invalid value: integer `300`, expected u8");
    assert_eq!(err("hal.flex.tolerance = \"x\"\n"), "c.toml:1: field `hal.flex.tolerance`: invalid type: string \"x\", expected f32");
    assert_eq!(err("window = 5\n"), "c.toml:1: field `window`: invalid type: integer `5`, expected struct WindowConfig");
    assert_eq!(err("[realtime]\nsched_fifo = true\ncpus = [1, \"a\"]\n"), "c.toml:3: field `realtime.cpus`: invalid type: string \"a\", expected usize");
    assert_eq!(err("[ipc]\ncontrol = \"yes\"\n"), "c.toml:2: field `ipc.control`: invalid type: string \"yes\", expected a boolean");
    // Of two bad values, the first in the file, named right.
    assert_eq!(err("[window]\nhop = \"a\"\n[model]\nthreads = \"b\"\n"), "c.toml:2: field `window.hop`: invalid value: string \"a\", expected a hop in samples or \"auto\"");
    // Syntax errors and unknown keys keep the parser's words.
    assert!(err("[window\n").starts_with("c.toml:1: "), "{}", err("[window\n"));
    assert!(err("[voter]\nsize = 5\n").starts_with("c.toml:2: unknown field `size`"), "{}", err("[voter]\nsize = 5\n"));
}
