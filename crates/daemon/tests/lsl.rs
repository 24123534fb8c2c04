//! The daemon over the Lab Streaming Layer, with pylsl as the other side (`tests/lsl_peer.py`)
//! and the liblsl that the pylsl wheel ships. `./scripts/test.sh` installs pylsl into `.venv`
//! (requirements-test.txt); without it these tests fail saying so, they do not pass silently.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use emg_daemon::config::{Config, LslOutlet, SourceKind};
use emg_daemon::emg_source::LiveSource;
use emg_daemon::monitor::View;
use emg_daemon::{run_pipeline, RunOptions};
use emg_io::lsl::{Lsl, LslQuery, LslSource, LslSourceConfig};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::Source;
use iceoryx2::prelude::*;
use test_support::alloc::{count_allocations, count_allocations_on_threads, CountingAlloc};

/// Counts on the calling thread (`count_allocations`) or on the daemon's stage threads past
/// their start-up (`count_allocations_on_threads`, as tests/steady_state_alloc.rs).
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::with_thread_filter(emg_daemon::on_stage_thread);

/// The simulator path's floor (tests/pipeline.rs, where the figures and the reason are): the
/// same subject, session and model; measured here 0.650.
const VOTED_ACCURACY_FLOOR: f64 = 0.5;

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

const HOW: &str = "run ./scripts/test.sh (it installs requirements-test.txt, pylsl included, into .venv), or: .venv/bin/pip install pylsl==1.18.6";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The venv's Python and the pylsl wheel's liblsl; a clear failure when either is missing.
struct Py {
    python: PathBuf,
    liblsl: PathBuf,
}

fn py() -> Py {
    let python = root().join(".venv/bin/python");
    assert!(python.exists(), "{} is missing: the LSL tests use Python with pylsl as the other side; {HOW}", python.display());
    let out = Command::new(&python).args(["-c", "import pylsl, os; print(os.path.dirname(pylsl.__file__))"]).output().unwrap_or_else(|e| panic!("running {}: {e}; {HOW}", python.display()));
    assert!(out.status.success(), "pylsl is not installed in .venv ({}); {HOW}", String::from_utf8_lossy(&out.stderr).trim());
    let liblsl = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()).join("lib/liblsl.so");
    assert!(liblsl.exists(), "{} is missing (the pylsl wheel ships liblsl there); {HOW}", liblsl.display());
    Py { python, liblsl }
}

/// A pylsl process, killed when dropped.
struct Peer(Child);

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn peer(py: &Py, log: &str, args: &[&str]) -> Peer {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lsl_peer.py");
    let log = std::fs::File::create(tmp(log)).unwrap();
    Peer(Command::new(&py.python).arg(script).args(args).stdout(Stdio::null()).stderr(log).spawn().unwrap())
}

fn unique(name: &str) -> String {
    format!("emgtest-{name}-{}", std::process::id())
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("emg-daemon-lsl-{}-{name}", std::process::id()))
}

/// Polls until `path` holds a line, for up to `timeout`.
fn first_line(path: &Path, timeout: Duration) -> String {
    let t0 = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(path) {
            if let Some(l) = s.lines().next().filter(|_| s.ends_with('\n')) {
                return l.to_string();
            }
        }
        assert!(t0.elapsed() < timeout, "{} not written within {timeout:?}", path.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn lsl_cfg(py: &Py, instance: &str, name: &str) -> Config {
    let mut c = Config::default();
    c.window.hop = emg_daemon::config::Hop::Samples(200); // the paper's loop, as in tests/pipeline.rs: CPU to spare on 2 cores
    c.model.threads = 1.into();
    c.ipc.instance = format!("{instance}_{}", std::process::id());
    c.source.kind = SourceKind::Lsl;
    c.source.lsl.name = Some(name.to_string());
    c.source.lsl.resolve_timeout_s = 30.0;
    c.lsl.library = Some(py.liblsl.clone());
    c
}

/// Simulated EMG of a training subject's new session (as tests/pipeline.rs), written as raw
/// float32 frames for the Python outlet; the labels stay here.
/// The LSL source as these tests read the peer's 8-channel, 2000 Hz outlets.
fn source_cfg(query: LslQuery) -> LslSourceConfig {
    LslSourceConfig { query, resolve_timeout: Duration::from_secs(30), channels: 8, sample_rate_hz: 2000.0, gap_s: 0.02, max_rate_error: 0.01, scale: 1.0 }
}

fn simulated_session(seconds: usize, path: &Path) -> Vec<Option<u8>> {
    let cfg = SimConfig { subject_seed: 1, session_seed: 11, schedule: Schedule::Random { hold_s: (1.5, 2.5), rest_s: 0.0, count: None }, ..SimConfig::default() };
    let mut sim = Simulator::new(cfg).unwrap();
    let (mut frames, mut labels) = (vec![0.0f32; 200 * 8], vec![None; 200]);
    let mut all = Vec::new();
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    while all.len() < seconds * 2000 {
        let c = sim.read(&mut frames, &mut labels).unwrap().unwrap();
        for v in &frames[..c.frames * 8] {
            f.write_all(&v.to_le_bytes()).unwrap();
        }
        all.extend_from_slice(&labels[..c.frames]);
    }
    f.flush().unwrap();
    all
}

#[test]
fn emg_over_lsl_is_classified_an_outlet_restart_is_a_stall_and_votes_go_back_out_on_lsl() {
    let _g = serial();
    let py = py();
    let name = unique("emg");
    let data = tmp("emg.f32");
    let labels = simulated_session(45, &data);
    let start_file = tmp("start.txt");
    let (pause_at, pause_for) = (14.0, 3.0);
    let _outlet = peer(
        &py,
        "outlet.log",
        &["outlet", "--name", &name, "--data", data.to_str().unwrap(), "--duration", "45", "--start-out", start_file.to_str().unwrap(), "--pause-at", "14", "--pause-for", "3"],
    );
    let start: f64 = first_line(&start_file, Duration::from_secs(60)).parse().unwrap();
    let mut c = lsl_cfg(&py, "lslrun", &name);
    c.lsl.outlets = vec![LslOutlet::Prediction, LslOutlet::Vote, LslOutlet::Command];
    let votes_file = tmp("votes.txt");
    let vote_stream = format!("emg-hand {} vote", c.ipc.instance);
    let _inlet = peer(&py, "inlet.log", &["inlet", "--name", &vote_stream, "--duration", "60", "--out", votes_file.to_str().unwrap()]);
    let opts = RunOptions { duration: Some(Duration::from_secs(34)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    // Steady state before the pause: the LSL source and the outlet thread allocate nothing (the
    // other stages one per iceoryx2 loan, see tests/steady_state_alloc.rs).
    let counting = std::thread::spawn(|| {
        // From 2 s after the stages run (see tests/steady_state_alloc.rs), well before the pause.
        let loans = || emg_daemon::stage::LOANS.load(std::sync::atomic::Ordering::SeqCst);
        let (t0, before) = (std::time::Instant::now(), loans());
        while loans() == before && t0.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_secs(2));
        count_allocations_on_threads(|| {
            let l0 = emg_daemon::stage::LOANS.load(std::sync::atomic::Ordering::SeqCst);
            std::thread::sleep(Duration::from_secs(4));
            emg_daemon::stage::LOANS.load(std::sync::atomic::Ordering::SeqCst) - l0
        })
    });
    let r = run_pipeline::<local::Service>(&c, &opts).unwrap();
    let (loans, allocs) = counting.join().unwrap();
    eprintln!("steady state over LSL: {allocs} allocations on stage threads, {loans} iceoryx2 loans");
    assert!(loans > 300 && allocs as u64 <= loans + 8, "{allocs} allocations on stage threads for {loans} iceoryx2 loans in 4 s over LSL");
    let stats = r.lsl.clone().expect("an LSL source reports its counters");
    eprintln!("{}", stats.summary());
    eprintln!("faults {:?}, stalls {:?}, outlets {:?}", r.faults, r.stalls, r.lsl_outlets);
    // The outlet's restart: a stall the watchdog answered, then a gap of about the pause.
    // The hand stage's watchdog put the hand in its safe state (it names the stage whose output
    // is oldest: the source, or the inference stage when the outlet stopped just after a
    // window), and the source named the stream that stopped.
    assert!(r.faults.contains_key("source stall") || r.faults.contains_key("stage stall"), "the outlet's pause trips the watchdog: {:?} {:?}", r.faults, r.stalls);
    assert!(r.faults.contains_key("source error"), "the source reports the silent stream: {:?}", r.faults);
    assert!(r.safe_samples > 100, "{} of {} hand states safe", r.safe_samples, r.hand_samples);
    let g = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    assert!(g(&stats.gaps) >= 1, "{}", stats.summary());
    let missing = g(&stats.missing_frames) as f64 / 2000.0;
    assert!((pause_for * 0.8..pause_for + 5.0).contains(&missing), "{missing} s missing for a {pause_for} s pause: {}", stats.summary());
    assert!(r.predictions > 150, "{} windows", r.predictions);
    let (pushed, refused) = r.lsl_outlets.expect("outlets configured");
    assert!(pushed > 150 && refused == 0, "{pushed} pushed, {refused} refused");
    // The votes as a pylsl inlet saw them: each stamped with the LSL time of its window's last
    // EMG sample, which names the sample and so the true gesture.
    let t0 = Instant::now();
    let votes = loop {
        let text = std::fs::read_to_string(&votes_file).unwrap_or_default();
        let votes: Vec<(f64, f64, u32)> = text
            .lines()
            .skip(1)
            .filter_map(|l| {
                let v: Vec<f64> = l.split(' ').filter_map(|x| x.parse().ok()).collect();
                (v.len() == 4).then(|| (v[0], v[1], v[2] as u32))
            })
            .collect();
        if votes.len() as u64 + 20 >= pushed / 3 || t0.elapsed() > Duration::from_secs(20) {
            break votes;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(votes.len() > 100, "{} votes read over LSL", votes.len());
    // The outlet describes itself: one vote per 100 ms hop, its channels named.
    let header = first_line(&votes_file, Duration::from_secs(1));
    assert_eq!(header, "ready EMGHandVote 10.0 class/class index majority/boolean", "the vote outlet's type, rate and channels");
    let (mut labelled, mut correct, mut after_pause) = (0u64, 0u64, 0u64);
    let mut grid: Option<i64> = None;
    let resume = start + pause_at + pause_for;
    for &(ts, got, class) in &votes {
        let k = ((ts - start) * 2000.0).round() as i64;
        assert!(k >= 0 && (ts - start) < 60.0, "vote at {ts}: outside the EMG's time ({start} on)");
        // Received after its sample, and not from another clock or the stream's start (tens of
        // seconds off); how soon is latency, which bench/ measures, not this test: on a busy
        // 2-core machine a debug engine behind the hop queues seconds of EMG in liblsl.
        assert!(got >= ts && got - ts < 15.0, "a vote received {:.3} s after its EMG sample", got - ts);
        if ts > resume + 0.5 {
            after_pause += 1;
        }
        // Windows end every hop (200 samples) of the EMG, so do the votes' timestamps (the
        // grid may shift once, at the gap).
        if ts < start + pause_at - 0.5 {
            let g0 = *grid.get_or_insert(k);
            let off = (k - g0).rem_euclid(200);
            assert!(off <= 10 || off >= 190, "vote at sample {k} is off the window grid of {g0} by {off}");
        }
        if let Some(Some(truth)) = labels.get(k as usize % labels.len()) {
            labelled += 1;
            correct += u64::from(u32::from(*truth) == class);
        }
    }
    assert!(after_pause > 50, "control resumed after the outlet came back: {after_pause} votes after it");
    let acc = correct as f64 / labelled.max(1) as f64;
    eprintln!("voted accuracy over LSL {acc:.3} ({correct} of {labelled})");
    assert!(acc >= VOTED_ACCURACY_FLOOR, "voted accuracy {acc:.3} ({correct} of {labelled})");
}

#[test]
fn streams_of_the_wrong_shape_are_refused_naming_both_figures() {
    let py = py();
    let name = unique("shape");
    let _p = peer(&py, "shapes.log", &["shapes", "--name", &name, "--duration", "120"]);
    let open = |stream: &str, timeout: f64| {
        let mut c = lsl_cfg(&py, "shape", stream);
        c.source.lsl.resolve_timeout_s = timeout;
        LiveSource::open_for_model(&c, Some(&emg_daemon::model::ModelDesc::from(&emg_cnn::ModelSpec::table1()))).map(|_| ()).unwrap_err().to_string()
    };
    let e = open(&format!("{name}-16ch"), 30.0);
    assert!(e.contains(&format!("LSL stream \"{name}-16ch\" (source id \"{name}-16ch-id\") has 16 channels, the model expects 8")), "{e}");
    let e = open(&format!("{name}-1khz"), 30.0);
    assert!(e.contains("has a nominal rate of 1000 samples/s, the model expects 2000"), "{e}");
    let e = open(&format!("{name}-int16"), 30.0);
    assert!(e.contains("sends int16 samples, the daemon needs float32 or double64"), "{e}");
    let e = open(&format!("{name}-nobody"), 1.0);
    assert!(e.contains(&format!("no LSL stream with name \"{name}-nobody\" found within 1 s")), "{e}");
}

/// Two outlets answer the configured name: the daemon would read whichever answered first (an
/// amplifier or any host on the network with a stream of that name), so the start is refused
/// naming both; a source id that only one has picks it.
#[test]
fn two_streams_answering_the_query_are_refused_naming_both() {
    let py = py();
    let name = unique("twins");
    let starts = [tmp("twin-a.start"), tmp("twin-b.start")];
    let _a = peer(&py, "twin-a.log", &["outlet", "--name", &name, "--source-id", "amp-a", "--duration", "60", "--start-out", starts[0].to_str().unwrap()]);
    let _b = peer(&py, "twin-b.log", &["outlet", "--name", &name, "--source-id", "amp-b", "--duration", "60", "--start-out", starts[1].to_str().unwrap()]);
    let lsl = Lsl::load(Some(&py.liblsl), None).unwrap();
    let cfg = |source_id: Option<&str>| source_cfg(LslQuery { name: Some(name.clone()), source_id: source_id.map(String::from), ..LslQuery::default() });
    // Both outlets up: the one with source id amp-b is found by itself first.
    let b = LslSource::open(lsl, cfg(Some("amp-b"))).unwrap();
    assert!(b.stream().contains("amp-b"), "{}", b.stream());
    drop(b);
    let t0 = Instant::now();
    let e = loop {
        match LslSource::open(lsl, cfg(None)) {
            Err(e) => break e.to_string(),
            // Resolved before the second outlet answered; it is there by now.
            Ok(s) => {
                assert!(t0.elapsed() < Duration::from_secs(20), "two outlets named {name} and the start took {}", s.stream());
                std::thread::sleep(Duration::from_millis(500));
            }
        }
    };
    assert!(e.contains(&format!("LSL streams with name \"{name}\": 2 answer")), "{e}");
    assert!(e.contains("(source id \"amp-a\") on host") && e.contains("(source id \"amp-b\") on host") && e.contains("source.lsl.source_id"), "{e}");
}

#[test]
fn without_liblsl_the_start_fails_saying_where_it_looked() {
    let mut c = Config::default();
    c.source.kind = SourceKind::Lsl;
    c.source.lsl.name = Some("EMG".into());
    c.lsl.library = Some("/nonexistent/liblsl.so".into());
    let e = format!("{:#}", LiveSource::open(&c).unwrap_err());
    assert!(e.contains("liblsl not found; tried lsl.library = /nonexistent/liblsl.so") && e.contains("pip install pylsl==1.18.6"), "{e}");
    // The binary, with the library named by the environment.
    let instance = unique("nolib");
    let out = Command::new(env!("CARGO_BIN_EXE_daemon"))
        .args(["--lsl-name", "EMG", "--duration", "2", "--quiet", "--hop", "200", "--instance", &instance])
        .env("EMG_HAND_LIBLSL", "/nonexistent/liblsl.so")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("EMG_HAND_LIBLSL=/nonexistent/liblsl.so") && err.contains("site-packages/pylsl/lib/liblsl.so"), "{err}");
    // Outlets need the library too, whatever the source.
    let _g = serial();
    let mut c = Config::default();
    c.ipc.instance = format!("nolib_{}", std::process::id());
    c.window.hop = emg_daemon::config::Hop::Samples(200);
    c.model.threads = 1.into();
    c.lsl.outlets = vec![LslOutlet::Vote];
    c.lsl.library = Some("/nonexistent/liblsl.so".into());
    let opts = RunOptions { duration: Some(Duration::from_secs(1)), record: None, overwrite: false, view: View::Silent, fault: None, slow_engine: None };
    let e = format!("{:#}", run_pipeline::<local::Service>(&c, &opts).unwrap_err());
    assert!(e.contains("loading liblsl for the outlets") && e.contains("/nonexistent/liblsl.so"), "{e}");
}

#[test]
fn hostile_timestamps_and_samples_are_counted_not_trusted_and_reads_do_not_allocate() {
    let py = py();
    let name = unique("hostile");
    let _p = peer(&py, "hostile.log", &["hostile", "--name", &name, "--duration", "60"]);
    let lsl = Lsl::load(Some(&py.liblsl), None).unwrap();
    let cfg = source_cfg(LslQuery { name: Some(name.clone()), ..LslQuery::default() });
    let mut src = LslSource::open(lsl, cfg).unwrap();
    let stats = src.stats();
    let (mut frames, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let mut chunks = Vec::new();
    let mut nan_seen = false;
    let mut delivered = 0;
    let mut allocations = 0;
    let t0 = Instant::now();
    // 1000 samples are pushed (with 1000 missing in between).
    while delivered < 1000 && t0.elapsed() < Duration::from_secs(40) {
        let (r, n) = count_allocations(|| src.read(&mut frames, &mut labels));
        let c = r.unwrap().unwrap();
        if delivered > 0 {
            allocations += n; // after the first frames: the steady state
        }
        nan_seen |= frames[..c.frames * 8].iter().any(|v| v.is_nan());
        if c.frames > 0 {
            assert!(labels[..c.frames].iter().all(Option::is_none));
            chunks.push(c);
            delivered += c.frames;
        }
    }
    eprintln!("{}", stats.summary());
    assert_eq!(delivered, 1000, "every pushed sample is delivered: {}", stats.summary());
    assert_eq!(allocations, 0, "reads allocated");
    assert!(nan_seen, "a NaN sample is passed on (the signal check faults its window)");
    let g = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    assert!(g(&stats.non_finite_samples) >= 1 && g(&stats.bad_timestamps) == 1, "{}", stats.summary());
    assert!(g(&stats.backwards) == 1 && g(&stats.gaps) == 2, "{}", stats.summary());
    assert!((999..=1001).contains(&g(&stats.missing_frames)), "{}", stats.summary());
    // Chunks never span a discontinuity: the sequence jumps by the gap, and by one frame at the
    // clock's jump back.
    let mut jumps = Vec::new();
    for w in chunks.windows(2) {
        let end = w[0].first_seq + w[0].frames as u64;
        assert!(w[1].first_seq >= end, "{:?}", w);
        if w[1].first_seq > end {
            jumps.push((end, w[1].first_seq - end));
        }
        assert_eq!(w[1].timestamp_ns, (w[1].first_seq as f64 * 1e9 / 2000.0) as u64);
    }
    assert_eq!(jumps.len(), 2, "{jumps:?}");
    assert_eq!((jumps[0].0, jumps[1].0), (400, 1600), "{jumps:?}");
    assert!((999..=1001).contains(&jumps[0].1) && jumps[1].1 == 1, "{jumps:?}");
}

#[test]
fn a_sender_off_its_nominal_rate_is_reported_once_and_followed_without_false_gaps() {
    let py = py();
    let name = unique("drift");
    let _p = peer(&py, "drift.log", &["drift", "--name", &name, "--duration", "60", "--actual-rate", "2030"]);
    let lsl = Lsl::load(Some(&py.liblsl), None).unwrap();
    let cfg = source_cfg(LslQuery { name: Some(name.clone()), ..LslQuery::default() });
    let mut src = LslSource::open(lsl, cfg).unwrap();
    let stats = src.stats();
    let (mut frames, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let mut drift = Vec::new();
    let t0 = Instant::now();
    // The rate is judged over 5 s of the stream; read well past that.
    while t0.elapsed() < Duration::from_secs(12) {
        match src.read(&mut frames, &mut labels) {
            Ok(_) => {}
            Err(e) => {
                assert!(e.is_transient(), "{e}");
                drift.push(e.to_string());
            }
        }
    }
    eprintln!("{}; {drift:?}", stats.summary());
    let g = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    assert_eq!(drift.len(), 1, "reported once while it lasts: {drift:?}");
    assert!(drift[0].contains(&format!("LSL stream \"{name}\"")) && drift[0].contains("differs from its nominal 2000"), "{}", drift[0]);
    let measured = f64::from_bits(g(&stats.measured_rate_bits));
    assert!((2015.0..2045.0).contains(&measured), "measured {measured}");
    assert_eq!(g(&stats.gaps), 0, "a slow drift is followed, not taken for gaps: {}", stats.summary());
    assert!(g(&stats.frames) > 15_000, "{}", stats.summary());
}

#[test]
fn an_outlet_liblsl_cannot_recover_is_found_again_by_name() {
    let py = py();
    let name = unique("restart");
    let _p = peer(&py, "restart.log", &["restart", "--name", &name, "--duration", "60"]);
    let lsl = Lsl::load(Some(&py.liblsl), None).unwrap();
    let cfg = source_cfg(LslQuery { name: Some(name.clone()), ..LslQuery::default() });
    let mut src = LslSource::open(lsl, cfg).unwrap();
    let stats = src.stats();
    let (mut frames, mut labels) = (vec![0.0f32; 20 * 8], vec![None; 20]);
    let g = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    let mut errors = Vec::new();
    let mut after = 0;
    let t0 = Instant::now();
    // Read until 2 s of samples came after the reconnection (or give up after 40 s).
    while after < 4000 && t0.elapsed() < Duration::from_secs(40) {
        match src.read(&mut frames, &mut labels) {
            Ok(Some(c)) if g(&stats.reconnects) > 0 => after += c.frames,
            Ok(_) => {}
            Err(e) => {
                assert!(e.is_transient(), "{e}");
                if errors.len() < 50 {
                    errors.push(e.to_string());
                }
            }
        }
    }
    eprintln!("{}; {:?}", stats.summary(), &errors[..errors.len().min(3)]);
    assert!(after >= 4000, "samples after the outlet came back: {after}; {}", stats.summary());
    assert!(g(&stats.reconnects) >= 1, "{}", stats.summary());
    assert!(errors.iter().any(|e| e.contains("lost; reconnecting") || e.contains("no samples for")), "{errors:?}");
    assert!(g(&stats.gaps) >= 1, "the outage is a gap: {}", stats.summary());
}
