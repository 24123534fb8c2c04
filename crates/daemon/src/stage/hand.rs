//! The hand stage: `command` -> limiter, safe state, watchdog -> the hand -> `hand`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;

use hand_hal::safety::{Limiter, SafeReason, SafeState, Supervisor};
use hand_hal::Hand;

use super::{stalled_stage, Counters, Gate};
use crate::config::Config;
use crate::ipc::{listener, send, stage_subscriber, topic_publisher, topic_ready, wait, Inbox, Open, Received, Trust};
use crate::os::now_ns;
use crate::payload::*;
use crate::topic::{Commands, HandStates, HealthReports};

/// The longest the hand stage spends bringing the hand to its safe state when the daemon stops
/// (the limiter's rate; at the default 4 per second a fully closed finger relaxes in 0.25 s).
pub const SHUTDOWN_RAMP: Duration = Duration::from_secs(2);

/// What the hand stage takes of the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandSettings {
    /// The control period (`hal.period_ms`).
    pub period: Duration,
    /// The command limiter (`[limiter]`).
    pub limiter: hand_hal::safety::LimiterConfig,
    /// Where the hand goes on every doubt (`safety.safe_state`).
    pub safe_state: SafeState,
    /// The watchdog is automatic (`safety.watchdog_ms = 0`): at least two hops in force plus
    /// 5 ms, as the automatic hop changes ([`Counters::hop_ns`]).
    pub auto_watchdog: bool,
}

impl HandSettings {
    /// The hand stage's part of `cfg`.
    pub fn of(cfg: &Config) -> HandSettings {
        HandSettings { period: Duration::from_secs_f64(cfg.hal.period_ms / 1000.0), limiter: cfg.limiter, safe_state: cfg.safety.safe_state.hal(), auto_watchdog: cfg.safety.watchdog_ms == 0.0 }
    }
}

/// The hand's safe state written directly, without the limiter: what is left to do when the
/// hand stage itself failed (a panic or an error) and its supervisor is gone.
pub fn force_safe<H: Hand>(safe_state: SafeState, hand: &mut H) {
    if safe_state == SafeState::Relax {
        let _ = hand.set_command(&[0.0; 5]);
    }
}

/// `command` -> limiter, safe state, watchdog -> the hand -> `hand`. A watchdog trip (no command
/// in time) or a hand error is published on `health`, naming the stalled stage. Only the
/// decision stage's commands are heeded ([`Trust`]); a malformed one from it is a fault. When
/// `stop` is set the hand is brought to its safe state through the limiter (at most
/// [`SHUTDOWN_RAMP`]) and a last [`HandState`] with `safe = 4` is published. A command written
/// to the hand more than `deadline` (one hop) after its window's last sample came in is late:
/// the next window was already due; it is counted in [`Counters::late_commands`]. The hand
/// arrives through `handed` once every stage has made its ports ([`Gate`]) and is kept in
/// `slot`, where the caller can still make it safe when this stage fails.
#[allow(clippy::too_many_arguments)]
pub fn hand_stage<S: Service, H: Hand>(
    instance: &str,
    settings: HandSettings,
    watchdog: Duration,
    deadline: Duration,
    stop: &AtomicBool,
    gate: &Gate,
    counters: &Counters,
    trust: &Trust,
    handed: &std::sync::mpsc::Receiver<H>,
    slot: &mut Option<H>,
) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = instance;
    let cmd = Inbox::new(stage_subscriber::<S, Commands>(&node, inst)?, &trust.command, trust);
    let cmd_ready = listener(&topic_ready::<S, Commands>(&node, inst, Open::Existing)?)?;
    let state = topic_publisher::<S, HandStates>(&node, inst)?;
    let health = topic_publisher::<S, HealthReports>(&node, inst)?;
    if !gate.pass(stop, || crate::ipc::connect(&[&state, &health]))? {
        return Ok(());
    }
    let Ok(hand) = handed.recv() else { return Ok(()) };
    let hand = slot.insert(hand);
    let limiter = Limiter::new(settings.limiter, [0.0; 5])?;
    let safe_state = settings.safe_state;
    let start = now_ns();
    let mut watchdog_ns = watchdog.as_nanos() as u64;
    let mut deadline_ns = deadline.as_nanos() as u64;
    // The watchdog as a reload left it (the engine's work), and the hop as last read.
    let mut engine_watchdog_ns = watchdog_ns;
    let mut sup = Supervisor::new(limiter, safe_state, watchdog);
    let mut positions = [0.0f32; 5];
    let mut last_ingest = 0u64;
    let (mut pending, mut command_ns, mut applied_ns) = (None::<(u64, u64)>, 0u64, 0u64);
    let mut errors = 0u32;
    let mut stall_reported = false;
    let period = settings.period;
    let mut next_tick = now_ns();
    let mut last_advance = now_ns();
    let mut out;
    let mut stop_at: Option<u64> = None;
    super::mark_stage_thread();
    loop {
        // SIGINT / SIGTERM / SIGQUIT directly as well: the observer passes them on to the other
        // stages, and an observer blocked in a write (a paused pipe) must not keep the hand moving.
        let stopping = stop.load(Ordering::Relaxed) || crate::os::shutdown_requested();
        if stopping && stop_at.is_none() {
            stop_at = Some(now_ns());
        }
        // Sleep until the next control period, or until a command arrives.
        let t = now_ns();
        if t < next_tick {
            wait(&cmd_ready, Duration::from_nanos(next_tick - t))?;
        }
        let t = now_ns();
        let on_tick = t >= next_tick;
        if on_tick {
            next_tick = (next_tick + period.as_nanos() as u64).max(t);
        }
        let now = Duration::from_nanos(t - start);
        // A reload may have changed the automatic watchdog, the automatic hop the deadline and
        // the watchdog's floor (two atomic reads a period).
        let w = counters.watchdog_ns.load(Ordering::Relaxed);
        if w != 0 {
            engine_watchdog_ns = w;
        }
        let h = counters.hop_ns.load(Ordering::Relaxed);
        if h != 0 {
            deadline_ns = h;
        }
        let w = if settings.auto_watchdog { engine_watchdog_ns.max(2 * deadline_ns + 5_000_000) } else { engine_watchdog_ns };
        if w != watchdog_ns {
            watchdog_ns = w;
            sup.set_watchdog(Duration::from_nanos(w));
        }
        while let Some(received) = cmd.receive(Command::check)? {
            match received {
                Received::Valid(c) if c.fault == 0 && !stopping => {
                    if sup.command(c.fingers, now).is_ok() {
                        pending = Some((c.ingest_ns, c.published_ns));
                    }
                }
                _ => sup.fault(now),
            }
        }
        if stopping {
            sup.fault(now);
        }
        out = sup.tick(now);
        let watchdog = sup.safe() == Some(SafeReason::Watchdog);
        if watchdog && !stall_reported {
            stall_reported = true;
            let (kind, stage) = stalled_stage(counters, now_ns(), watchdog_ns);
            send(&health, Health::event(Stage::Hand, kind, -1, Some(stage)))?;
        } else if !watchdog && stall_reported {
            stall_reported = false;
            send(&health, Health::event(Stage::Hand, FaultKind::None, -1, None))?;
        }
        if hand.set_command(&out).is_ok() && hand.read_positions(&mut positions).is_ok() {
            if let Some((ingest, published)) = pending.take() {
                (last_ingest, command_ns, applied_ns) = (ingest, published, now_ns());
                if applied_ns.saturating_sub(ingest) > deadline_ns {
                    counters.late_commands.fetch_add(1, Ordering::Relaxed);
                }
            }
            if sup.hand_failing() {
                sup.hand_answered(now);
                send(&health, Health::event(Stage::Hand, FaultKind::None, -1, None))?;
            }
        } else {
            errors = errors.saturating_add(1);
            // Held safe until the hand answers again (a command between two failed reads would
            // otherwise step the output toward it).
            let first = !sup.hand_failing();
            sup.hand_failed(now);
            pending = None; // not applied
            if first {
                send(&health, Health::event(Stage::Hand, FaultKind::Hand, -1, None))?;
            }
        }
        hand.advance(Duration::from_nanos(t - last_advance));
        last_advance = t;
        let code = |sup: &Supervisor| match sup.safe() {
            None => 0,
            Some(SafeReason::Watchdog) => 1,
            Some(SafeReason::Fault) => 2,
            Some(SafeReason::Startup) => 3,
        };
        if stopping {
            let settled = safe_state == SafeState::Hold || out.iter().all(|v| *v <= 1e-4);
            if settled || Duration::from_nanos(t.saturating_sub(stop_at.unwrap_or(t))) > SHUTDOWN_RAMP {
                counters.stopped_safe.store(settled && !sup.hand_failing(), Ordering::SeqCst);
                send(&state, HandState { time_ns: now_ns(), ingest_ns: last_ingest, command_ns, applied_ns, output: out, positions, safe: 4, hand_errors: errors })?;
                return Ok(());
            }
        }
        if on_tick {
            send(&state, HandState { time_ns: t, ingest_ns: last_ingest, command_ns, applied_ns, output: out, positions, safe: code(&sup), hand_errors: errors })?;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{create_topic, notifier, notify, publisher};
    use hand_hal::Fingers;
    use iceoryx2::service::local;

    /// A hand the daemon knows nothing of (a user's own [`Hand`]): it keeps every output.
    #[derive(Default)]
    struct Logged {
        outputs: Vec<Fingers>,
        time: Duration,
    }

    impl Hand for Logged {
        type Error = std::convert::Infallible;

        fn set_command(&mut self, c: &Fingers) -> Result<(), Self::Error> {
            self.outputs.push(*c);
            Ok(())
        }

        fn read_positions(&mut self, out: &mut Fingers) -> Result<(), Self::Error> {
            *out = self.outputs.last().copied().unwrap_or_default();
            Ok(())
        }

        fn advance(&mut self, dt: Duration) {
            self.time += dt;
        }
    }

    #[test]
    fn the_hand_stage_drives_any_hand_through_the_limiter_and_leaves_it_relaxed() {
        type S = local::Service;
        let inst = format!("hand_stage_{}", std::process::id());
        let node = crate::ipc::node::<S>().unwrap();
        let commands = create_topic::<S, Commands>(&node, &inst).unwrap();
        let _states = create_topic::<S, HandStates>(&node, &inst).unwrap();
        let _health = create_topic::<S, HealthReports>(&node, &inst).unwrap();
        let ready = notifier(&topic_ready::<S, Commands>(&node, &inst, Open::Create).unwrap()).unwrap();
        let decision = publisher(&commands).unwrap();
        let (stop, gate, counters, trust) = (AtomicBool::new(false), Gate::default(), Counters::default(), Trust::default());
        trust.command.set(decision.id()).unwrap();
        let settings = HandSettings { period: Duration::from_millis(2), limiter: hand_hal::safety::LimiterConfig::default(), safe_state: SafeState::Relax, auto_watchdog: true };
        let (tx, rx) = std::sync::mpsc::sync_channel::<Logged>(1);
        let mut slot = None;
        std::thread::scope(|s| {
            let stage = s.spawn({
                let (inst, stop, gate, counters, trust, slot) = (&inst, &stop, &gate, &counters, &trust, &mut slot);
                move || hand_stage::<S, Logged>(inst, settings, Duration::from_secs(5), Duration::from_secs(1), stop, gate, counters, trust, &rx, slot)
            });
            gate.wait_ready(1, || None, Duration::from_secs(10)).unwrap();
            gate.open();
            tx.send(Logged::default()).unwrap();
            let close = Command { window_seq: 199, ingest_ns: now_ns(), published_ns: now_ns(), stream_ns: 0, fingers: [1.0; 5], fault: 0 };
            for _ in 0..50 {
                send(&decision, Command { published_ns: now_ns(), ..close }).unwrap();
                notify(&ready).unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
            stop.store(true, Ordering::SeqCst);
            stage.join().unwrap().unwrap();
        });
        let hand = slot.expect("the stage keeps the hand it was given");
        let peak = hand.outputs.iter().map(|o| o[0]).fold(0.0f32, f32::max);
        // 0.5 s of "close" at the limiter's rate moves the fingers, but not in one step.
        assert!(peak > 0.3 && hand.outputs[1][0] < 0.1, "peak {peak}, second output {:?}", hand.outputs[1]);
        let last = *hand.outputs.last().unwrap();
        assert!(last.iter().all(|v| *v <= 1e-4), "stopped in the safe state (relaxed): {last:?}");
        assert!(counters.stopped_safe.load(Ordering::SeqCst));
        assert!(hand.time > Duration::from_millis(400), "the stage lets the hand's time pass: {:?}", hand.time);
    }
}
