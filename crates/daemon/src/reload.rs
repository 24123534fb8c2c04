//! Model reload: the file waited for until quiet, loaded within the memory free now, checked
//! against the running model, and swapped in between two windows.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;

use crate::ipc::{self};
use crate::os::{now_ns, request_reload};
use crate::topic::{Controls, HandStates, HealthReports};
use crate::{config, model, os, payload, stage};

/// The model the daemon started with, as a reload is judged against it.
pub(crate) struct Running {
    /// Its description: what the source, the voter, the look-up table and the monitor were set
    /// up for.
    pub(crate) desc: model::ModelDesc,
    /// Its family: a reload to the other one is timed, not scaled.
    pub(crate) family: model::Family,
    /// Its multiply-adds per window.
    pub(crate) ops: u64,
    /// Its parameters and scratch, bytes.
    pub(crate) footprint: Option<u64>,
    /// The engine's start-up median per window.
    pub(crate) engine: Duration,
    /// The watchdog that was computed from it.
    pub(crate) watchdog: Duration,
}

/// What a reloaded model must keep from the running one: the window it reads (shape, sample
/// rate, units) and its classes, name for name in order, because the look-up table maps a class
/// index to fingers; with other classes the fingers would follow other gestures. The weights,
/// the hidden layers and the family (network or classical) may change; anything else needs a
/// restart with its table.
fn check_reload(path: &Path, running: &model::ModelDesc, new: &model::ModelDesc) -> anyhow::Result<()> {
    let f = path.display();
    if (new.window, new.channels) != (running.window, running.channels) {
        anyhow::bail!("{f}: a window of {} frames x {} channels differs from the running model's {} x {}", new.window, new.channels, running.window, running.channels);
    }
    if new.sample_rate_hz != running.sample_rate_hz {
        anyhow::bail!("{f}: sample_rate_hz {} differs from the running model's {} (the stream's rate)", new.sample_rate_hz, running.sample_rate_hz);
    }
    if new.units != running.units {
        anyhow::bail!("{f}: units {:?} differ from the running model's {:?}", new.units, running.units);
    }
    if new.class_names.len() != running.class_names.len() {
        anyhow::bail!("{f}: {} classes, the running model has {}", new.class_names.len(), running.class_names.len());
    }
    if let Some((i, (a, b))) = new.class_names.iter().zip(&running.class_names).enumerate().find(|(_, (a, b))| a != b) {
        anyhow::bail!(
            "{f}: class {i} is {a:?} where the running model's is {b:?}; the look-up table maps classes by index, so the fingers would follow other gestures (restart the daemon with this model and its table instead)"
        );
    }
    Ok(())
}

/// The engine's time per window for a reloaded model: the start-up median scaled by the
/// window's work (`new_ops` multiply-adds; the same kernel, precision and threads, so the time
/// follows the work). Timing the new engine on the loader thread instead would measure it
/// against the running one.
fn engine_time_after_reload(running: &Running, new_ops: u64) -> Duration {
    if running.ops == 0 || new_ops == 0 {
        return running.engine;
    }
    Duration::try_from_secs_f64(running.engine.as_secs_f64() * (new_ops as f64 / running.ops as f64)).unwrap_or(Duration::MAX)
}

/// What a reloaded model may cost, and where the bound comes from. The daemon drives a hand
/// while the file loads, and an allocation the kernel refuses ends the process (at once where
/// `mlockall` locks every new mapping), so the model must fit in the memory free now: its
/// parameters and scratch at most a quarter of `MemAvailable` (loading holds the file's bytes
/// and the kernels' packed weights beside the parameters for a moment), and never above the
/// start-up limit. Where /proc says nothing, twice the model the daemon started with.
fn reload_limits(mem_available: Option<u64>, running_footprint: Option<u64>) -> (emg_cnn::LoadLimits, String) {
    let start = emg_cnn::LoadLimits::DEFAULT;
    let mb = |b: u64| format!("{:.1} MB", b as f64 / 1e6);
    let known = running_footprint.unwrap_or(start.max_bytes);
    let (room, why) = match mem_available {
        Some(m) => (m / 4, format!("a model loaded while the hand runs may take at most a quarter of the memory free now ({} of {} available)", mb(m / 4), mb(m))),
        None => (
            known.saturating_mul(2),
            format!("the free memory is unknown (/proc/meminfo): a model loaded while the hand runs may take at most twice the running one ({})", mb(known.saturating_mul(2))),
        ),
    };
    if room >= start.max_bytes {
        return (start, format!("above the start-up limit ({}): no daemon loads it", mb(start.max_bytes)));
    }
    (emg_cnn::LoadLimits { max_bytes: room, ..start }, format!("{why}; restart the daemon with it to load it under the start-up limits"))
}

/// `Model::load_with_limits` for a reload, its size refusals saying where the limit comes from.
/// How long a reloaded file must have been left alone before it is read: a copy or an
/// in-place write still in progress (paused between blocks) would be read half old, half new.
const RELOAD_QUIET: Duration = Duration::from_millis(300);

/// Waits until `path` has not been modified for [`RELOAD_QUIET`], at most 5 s.
fn wait_until_quiet(path: &Path) -> anyhow::Result<()> {
    let t0 = std::time::Instant::now();
    loop {
        let modified = std::fs::metadata(path).and_then(|m| m.modified()).with_context(|| format!("{}", path.display()))?;
        let age = modified.elapsed().unwrap_or(Duration::ZERO);
        if age >= RELOAD_QUIET {
            return Ok(());
        }
        if t0.elapsed() > Duration::from_secs(5) {
            anyhow::bail!("{}: the file is still being written (modified {} ms ago, after 5 s of waiting); reload once it is complete", path.display(), age.as_millis());
        }
        std::thread::sleep(RELOAD_QUIET - age);
    }
}

fn load_for_reload(path: &Path, (limits, why): &(emg_cnn::LoadLimits, String)) -> anyhow::Result<model::AnyModel> {
    wait_until_quiet(path)?;
    model::AnyModel::load_with_limits(path, limits).map_err(|r| if r.size { r.error.context(why.clone()) } else { r.error })
}

/// Model reloads (SIGHUP, `daemon control reload`), off the hot path: the new file is loaded,
/// checked against the running model (`check_reload`) and turned into a session here. Where
/// its work per window differs, the automatic watchdog follows it (`Config::watchdog_for`):
/// lengthened before the slower model runs, shortened once the faster one is in.
pub(crate) fn reload_loop<S: Service>(
    cfg: &config::Config,
    stop: &AtomicBool,
    gate: &stage::Gate,
    counters: &stage::Counters,
    layout: &os::Layout,
    running: &Running,
    reload_tx: &std::sync::mpsc::Sender<Box<dyn model::WindowClassifier>>,
) -> anyhow::Result<()> {
    let rate = running.desc.sample_rate_hz;
    let mut watchdog = running.watchdog;
    // Control commands, when enabled, arrive here.
    let control = if cfg.ipc.control {
        let node = ipc::node::<S>()?;
        let f = ipc::open_topic::<S, Controls>(&node, &cfg.ipc.instance, 4)?;
        let sub = ipc::subscriber(&f, 4)?;
        Some((node, sub))
    } else {
        None
    };
    // Subscribers and listeners only: their publishers connect to them.
    if !gate.pass(stop, || Ok(()))? {
        return Ok(());
    }
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        // The latest control request taken now: the reload below (which reads the file after
        // it was taken) is its answer.
        let mut asked: Option<u64> = None;
        if let Some((_, sub)) = &control {
            while let Some(c) = sub.receive().map_err(|e| anyhow::anyhow!("control: {e:?}"))? {
                // The answer echoes the latest request's time and every client waits for an
                // echo at or past its own: a request stamped in the future (the clock is
                // CLOCK_MONOTONIC, shared by every process here) would answer requests not yet
                // made, so it is forged or broken, and ignored.
                let now = os::now_ns();
                if c.sent_ns > now {
                    log::warn!("control: a request stamped {} ns in the future ignored (forged or broken; sent_ns {})", c.sent_ns - now, c.sent_ns);
                } else if c.kind == payload::Control::RELOAD_MODEL {
                    asked = Some(asked.map_or(c.sent_ns, |a| a.max(c.sent_ns)));
                    request_reload();
                } else {
                    log::warn!("control: unknown command {} ignored", c.kind);
                }
            }
        }
        if !os::take_reload() {
            continue;
        }
        // Loading checks the file's limits and probes its outputs (finite on a probe window).
        let limits = reload_limits(emg_io::memory::available_bytes(), running.footprint);
        let loaded = load_for_reload(&cfg.model.path, &limits).and_then(|m| {
            check_reload(&cfg.model.path, &running.desc, &m.desc())?;
            let mut engine = layout.build_for_engine(|| m.classifier(&cfg.model)).context("starting the engine's threads")??;
            // The same family: the start-up time scaled by the work. Another family: its own
            // time here, beside the running engine (an overestimate: a longer watchdog).
            let time = if m.family() == running.family { engine_time_after_reload(running, m.ops_per_window()) } else { model::time_engine(engine.as_mut(), &running.desc, 9) };
            Ok((engine, cfg.watchdog_for(rate, time)))
        });
        let refused = match loaded {
            Ok((session, next)) => {
                // A longer watchdog is in force before the slower model runs, a shorter one only
                // once the faster model is in.
                let set = |w: Duration| counters.watchdog_ns.store(w.as_nanos() as u64, Ordering::Relaxed);
                let longer = next > watchdog;
                if longer {
                    set(next);
                }
                let sent = reload_tx.send(session).is_ok();
                if sent {
                    counters.reloads.fetch_add(1, Ordering::Relaxed);
                    if next != watchdog {
                        if !longer {
                            set(next);
                        }
                        log::warn!(
                            "model reload: the new model's work per window differs from the one the daemon started with; the automatic watchdog is now {:.0} ms (was {:.0})",
                            next.as_secs_f64() * 1e3,
                            watchdog.as_secs_f64() * 1e3
                        );
                        watchdog = next;
                    }
                } else if longer {
                    set(watchdog);
                }
                !sent
            }
            Err(e) => {
                counters.reload_failures.fetch_add(1, Ordering::Relaxed);
                log::warn!("model reload refused, the running model stays: {e:#}");
                true
            }
        };
        // Never backwards: a request stamped long ago must not take back an answer given (this
        // loop is the only writer).
        if let Some(ns) = asked.filter(|ns| *ns >= counters.control_answered_ns.load(Ordering::Acquire)) {
            counters.control_refused.store(refused, Ordering::Relaxed);
            counters.control_answered_ns.store(ns, Ordering::Release);
        }
    }
    Ok(())
}

/// Whether a live daemon holds `instance` (its `hand` service exists once the services of dead
/// processes are cleaned up). `false` where iceoryx2 cannot tell: the caller is `daemon
/// safe-state`, for which doubt means putting the hand in its safe state.
pub fn daemon_running<S: Service>(instance: &str) -> bool {
    let Ok(node) = ipc::node::<S>() else { return false };
    let _ = node.try_cleanup_dead_nodes();
    ipc::open_topic::<S, HandStates>(&node, instance, 16).is_ok()
}

/// What `daemon control reload` came to, as the daemon's health service reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReloadOutcome {
    /// The new file passed its checks and the inference stage runs it.
    SwappedIn,
    /// The file failed its checks (the daemon's log says why); the running model stays.
    Refused,
}

/// Asks the daemon on `instance` to reload its model file and waits, at most `limit`, for its
/// health service to answer this request (the daemon echoes the request's time with the outcome
/// of the reload that read the file after taking it). Fails, naming the instance, when no daemon
/// with `ipc.control = true` listens there, when the daemon stops reporting, or after `limit`.
pub fn reload_model<S: Service>(instance: &str, limit: Duration) -> anyhow::Result<ReloadOutcome> {
    let node = ipc::node::<S>()?;
    let f = ipc::open_topic::<S, Controls>(&node, instance, 4).map_err(|_| anyhow::anyhow!("no daemon listens for control commands on instance {instance:?} (is one running?)"))?;
    // Subscribed before the request goes out: the answer cannot be missed.
    let health = ipc::stage_subscriber::<S, HealthReports>(&node, instance)?;
    let p = f.publisher_builder().create().map_err(|e| anyhow::anyhow!("control publisher: {e:?}"))?;
    let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    let sent_ns = now_ns();
    let delivered = s.write_payload(payload::Control { sent_ns, kind: payload::Control::RELOAD_MODEL, _pad: 0 }).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    if delivered == 0 {
        anyhow::bail!("no daemon listens for control commands on instance {instance:?} (start it with ipc.control = true)");
    }
    // The sample lives in this publisher's memory until the daemon takes it: the publisher stays
    // until the answer comes. The inference stage reports once a second.
    let t0 = std::time::Instant::now();
    let mut last_report = t0;
    loop {
        while let Some(h) = health.receive().map_err(|e| anyhow::anyhow!("health of instance {instance:?}: {e:?}"))? {
            if h.stage != payload::Stage::Inference as u32 {
                continue;
            }
            last_report = std::time::Instant::now();
            if h.control_answered_ns >= sent_ns {
                return Ok(if h.control_refused != 0 { ReloadOutcome::Refused } else { ReloadOutcome::SwappedIn });
            }
        }
        if last_report.elapsed() > Duration::from_secs(5) {
            anyhow::bail!("the daemon on instance {instance:?} stopped reporting its health (is it stopping?); the reload's outcome is unknown");
        }
        if t0.elapsed() > limit {
            anyhow::bail!("the daemon on instance {instance:?} took the reload request but did not answer it within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reload while the file is written in place, by a writer that pauses between blocks
    /// (`rsync --inplace`, a copy over NFS): what is taken is the old file or the new one
    /// whole, never a mix. Before, the reload read whatever was on disk at that moment.
    #[test]
    fn a_reload_during_an_in_place_write_takes_one_whole_file_never_a_mix() {
        use std::io::{Seek, SeekFrom, Write};
        let tiny = emg_cnn::Model::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../emg-cnn/tests/fixtures/tiny.safetensors")).unwrap();
        let bytes = |seed| emg_cnn::Model::random(tiny.spec().clone(), seed).unwrap().to_safetensors_bytes(emg_cnn::StorageDtype::F32).unwrap();
        let (old, new) = (bytes(1), bytes(2));
        assert_eq!(old.len(), new.len());
        let names: Vec<String> = emg_cnn::expected_tensors(tiny.plan()).into_iter().map(|(n, _)| n).collect();
        let same = |a: &emg_cnn::Model, b: &[u8]| {
            let b = emg_cnn::Model::from_safetensors_bytes(b, "b").unwrap();
            names.iter().all(|n| a.tensor(n) == b.tensor(n))
        };
        let p = std::env::temp_dir().join(format!("emg-daemon-inplace-{}.safetensors", std::process::id()));
        let limits = reload_limits(Some(1 << 30), tiny.footprint().total_bytes(1));
        for round in 0..3 {
            std::fs::write(&p, &old).unwrap();
            std::thread::sleep(RELOAD_QUIET + Duration::from_millis(50));
            let writer = {
                let (p, new) = (p.clone(), new.clone());
                std::thread::spawn(move || {
                    let mut f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
                    f.seek(SeekFrom::Start(0)).unwrap();
                    for piece in new.chunks(new.len() / 8 + 1) {
                        f.write_all(piece).unwrap();
                        f.flush().unwrap();
                        std::thread::sleep(Duration::from_millis(60));
                    }
                })
            };
            std::thread::sleep(Duration::from_millis(90 + 40 * round));
            let got = load_for_reload(&p, &limits);
            writer.join().unwrap();
            match got {
                Ok(model::AnyModel::Network(m)) => assert!(same(&m, &new) || same(&m, &old), "round {round}: the reload took a mix of the two files"),
                Ok(other) => panic!("a network file loaded as {:?}", other.family()),
                Err(e) => assert!(format!("{e:#}").contains(&p.display().to_string()), "{e:#}"),
            }
        }
        let _ = std::fs::remove_file(&p);
    }

    fn running(engine_ms: u64) -> Running {
        let cfg = config::Config::default();
        let engine = Duration::from_millis(engine_ms);
        let spec = emg_cnn::ModelSpec::table1();
        Running {
            desc: model::ModelDesc::from(&spec),
            family: model::Family::Network,
            ops: ops(&spec),
            footprint: spec.footprint().ok().and_then(|f| f.total_bytes(1)),
            engine,
            watchdog: cfg.watchdog_for(2000.0, engine),
        }
    }

    fn ops(spec: &emg_cnn::ModelSpec) -> u64 {
        spec.flops().unwrap() / 2
    }

    #[test]
    fn a_reload_must_keep_the_window_and_the_classes_in_their_order() {
        let r = running(5);
        let p = Path::new("new.safetensors");
        assert!(check_reload(p, &r.desc, &r.desc).is_ok());
        // Other hidden layers are a model a person may fine-tune into: allowed.
        let mut narrower = emg_cnn::ModelSpec::table1();
        for l in &mut narrower.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 256;
            }
        }
        assert!(check_reload(p, &r.desc, &model::ModelDesc::from(&narrower)).is_ok());
        let mut window = r.desc.clone();
        window.window = 100;
        assert!(check_reload(p, &r.desc, &window).unwrap_err().to_string().contains("a window of 100 frames x 8 channels differs from the running model's 200 x 8"));
        // Two gestures swapped: the table would drive the other one's fingers.
        let mut swapped = r.desc.clone();
        swapped.class_names.swap(3, 5);
        let e = check_reload(p, &r.desc, &swapped).unwrap_err().to_string();
        assert!(e.starts_with("new.safetensors: class 3 is \"Thumb-Index\" where the running model's is \"Ring\""), "{e}");
        let mut rate = r.desc.clone();
        rate.sample_rate_hz = 1000.0;
        assert!(check_reload(p, &r.desc, &rate).unwrap_err().to_string().contains("sample_rate_hz 1000 differs from the running model's 2000"));
        let mut units = r.desc.clone();
        units.units = "uV".into();
        assert!(check_reload(p, &r.desc, &units).unwrap_err().to_string().contains("units \"uV\""));
        let mut fewer = r.desc.clone();
        fewer.class_names.pop();
        assert!(check_reload(p, &r.desc, &fewer).is_err());
    }

    /// A reload may not take the memory the running daemon needs: a quarter of what is free,
    /// at most the start-up limit; unknown, twice the running model.
    #[test]
    fn a_reload_must_fit_in_the_memory_free_now() {
        let spec = emg_cnn::ModelSpec::table1();
        let need = spec.footprint().unwrap().total_bytes(1).unwrap();
        let spec = Some(need);
        let big = reload_limits(Some(1 << 40), spec);
        assert_eq!(big.0.max_bytes, emg_cnn::LoadLimits::DEFAULT.max_bytes);
        assert!(big.1.starts_with("above the start-up limit (4295.0 MB)"), "{}", big.1);
        assert_eq!(reload_limits(Some(400_000_000), spec).0.max_bytes, 100_000_000);
        let unknown = reload_limits(None, spec);
        assert_eq!(unknown.0.max_bytes, 2 * need);
        assert!(unknown.1.starts_with("the free memory is unknown"), "{}", unknown.1);
        // The shipped model loads under the limit a 2 GB board with 600 MB free would set, and
        // is refused, naming the reason and the figures, where 100 MB are free.
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/table1-sim.safetensors");
        assert!(load_for_reload(&path, &reload_limits(Some(600_000_000), spec)).is_ok());
        let e = format!("{:#}", load_for_reload(&path, &reload_limits(Some(100_000_000), spec)).unwrap_err());
        assert!(
            e.starts_with("a model loaded while the hand runs may take at most a quarter of the memory free now (25.0 MB of 100.0 MB available); restart") && e.contains("table1-sim.safetensors"),
            "{e}"
        );
    }

    #[test]
    fn the_automatic_watchdog_follows_a_reloaded_model_s_work() {
        let cfg = config::Config::default();
        // An engine that cannot keep up (20 ms a window at a 10 ms hop): a long watchdog.
        let slow = running(20);
        assert!(slow.watchdog > cfg.watchdog(2000.0));
        // The same architecture again (a fine-tuned file): the same watchdog.
        assert_eq!(cfg.watchdog_for(2000.0, engine_time_after_reload(&slow, slow.ops)), slow.watchdog);
        // A narrower model (a quarter of the convolutions' work): its time per window falls
        // with its FLOPs, and so does the watchdog, to the keeping-up two hops + 5 ms.
        let mut narrower = emg_cnn::ModelSpec::table1();
        for l in &mut narrower.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 128;
            }
        }
        let t = engine_time_after_reload(&slow, ops(&narrower));
        assert!(t < Duration::from_millis(3), "{t:?}");
        assert_eq!(cfg.watchdog_for(2000.0, t), cfg.watchdog(2000.0));
        // A model on a fast engine that grows fourfold now needs the longer watchdog.
        let fast = running(2);
        let mut wider = emg_cnn::ModelSpec::table1();
        for l in &mut wider.layers {
            if let emg_cnn::Layer::Conv1d { filters, .. } = l {
                *filters = 1024;
            }
        }
        assert!(cfg.watchdog_for(2000.0, engine_time_after_reload(&fast, ops(&wider))) > fast.watchdog);
    }
}
