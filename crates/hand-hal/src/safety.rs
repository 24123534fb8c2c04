//! The last stage before the actuators: a command limiter and a safe state with a watchdog.
//!
//! [`Limiter`] clamps each finger command to [0, 1] and bounds its rate and acceleration.
//! [`Supervisor`] puts the hand in its safe state (relax: all 0, or hold: stay where it is) on
//! any reported fault or when no command arrived within the watchdog timeout, and leaves it only
//! on a fresh valid command that arrives after the fault. A failure of the hand itself holds the
//! safe state until the hand answers again ([`Supervisor::hand_failed`]).

use std::time::Duration;

/// Per-finger rate and acceleration limits, in command units (full stroke = 1) per second.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(deny_unknown_fields, default))]
pub struct LimiterConfig {
    /// Maximum |d command / dt|, per second.
    pub max_rate: f32,
    /// Maximum |d^2 command / dt^2|, per second squared.
    pub max_accel: f32,
}

impl Default for LimiterConfig {
    /// Full stroke in no less than 0.25 s, reaching full speed in 0.1 s.
    fn default() -> Self {
        LimiterConfig { max_rate: 4.0, max_accel: 40.0 }
    }
}

/// A command or configuration the limiter refuses.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LimitError {
    /// NaN or infinite target: never clamped, since it means the upstream stage is broken.
    #[error("finger {finger} target is {value}, not a number in [0, 1]")]
    NonFinite {
        /// Finger index (thumb = 0).
        finger: usize,
        /// Value.
        value: f32,
    },
    /// A non-positive or non-finite limit.
    #[error("limiter {field} must be a positive number, found {value}")]
    BadConfig {
        /// `max_rate` or `max_accel`.
        field: &'static str,
        /// Value.
        value: f32,
    },
    /// A non-positive time step.
    #[error("limiter time step must be positive, found {0:?}")]
    BadStep(Duration),
    /// A command while the hand has not answered since it failed ([`Supervisor::hand_failed`]).
    #[error("the hand has not answered since it failed: commands wait until it does")]
    HandFailing,
}

/// Rate- and acceleration-limited command follower, one state per finger.
#[derive(Debug, Clone)]
pub struct Limiter {
    cfg: LimiterConfig,
    pos: [f32; 5],
    vel: [f32; 5],
}

impl Limiter {
    /// Starts at `initial` (clamped to [0, 1]) at rest.
    pub fn new(cfg: LimiterConfig, initial: [f32; 5]) -> Result<Self, LimitError> {
        for (field, value) in [("max_rate", cfg.max_rate), ("max_accel", cfg.max_accel)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError::BadConfig { field, value });
            }
        }
        Ok(Limiter { cfg, pos: initial.map(|p| if p.is_finite() { p.clamp(0.0, 1.0) } else { 0.0 }), vel: [0.0; 5] })
    }

    /// The limiter's configuration.
    pub fn config(&self) -> LimiterConfig {
        self.cfg
    }

    /// Current output.
    pub fn output(&self) -> [f32; 5] {
        self.pos
    }

    /// Advances by `dt` toward `target` and returns the new output. Targets outside [0, 1] are
    /// clamped (that is this stage's job); NaN or infinite targets are an error and change
    /// nothing.
    pub fn step(&mut self, target: [f32; 5], dt: Duration) -> Result<[f32; 5], LimitError> {
        if let Some((finger, &value)) = target.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(LimitError::NonFinite { finger, value });
        }
        let h = dt.as_secs_f32();
        if h <= 0.0 {
            return Err(LimitError::BadStep(dt));
        }
        let (r, a) = (self.cfg.max_rate, self.cfg.max_accel);
        for (i, t) in target.iter().enumerate() {
            let d = t.clamp(0.0, 1.0) - self.pos[i];
            // The speed that reaches the target in one step, capped by the rate limit and by
            // the speed from which the acceleration limit can still stop at the target.
            let want = d.signum() * (d.abs() / h).min(r).min((2.0 * a * d.abs()).sqrt());
            let v = want.clamp(self.vel[i] - a * h, self.vel[i] + a * h).clamp(-r, r);
            self.pos[i] = (self.pos[i] + v * h).clamp(0.0, 1.0);
            self.vel[i] = v;
        }
        Ok(self.pos)
    }
}

/// What the hand does in the safe state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SafeState {
    /// Drive every finger to 0 (fully relaxed), rate-limited.
    #[default]
    Relax,
    /// Keep the last output.
    Hold,
}

/// Why the safe state was entered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeReason {
    /// No command within the watchdog timeout.
    Watchdog,
    /// A stage reported a fault (bad signal, stalled stage, bus error...).
    Fault,
    /// Not commanded yet since start.
    Startup,
}

/// Limiter + safe state + watchdog. Time is passed in explicitly (a monotonic clock reading),
/// so behaviour is deterministic and testable.
#[derive(Debug, Clone)]
pub struct Supervisor {
    limiter: Limiter,
    safe_state: SafeState,
    watchdog: Duration,
    last_command: Option<(Duration, [f32; 5])>,
    safe: Option<(SafeReason, Duration)>,
    last_tick: Option<Duration>,
    /// The hand failed and has not answered since: no command leaves the safe state.
    hand_failing: bool,
}

impl Supervisor {
    /// Starts in the safe state (reason `Startup`) until the first valid command.
    pub fn new(limiter: Limiter, safe_state: SafeState, watchdog: Duration) -> Self {
        Supervisor { limiter, safe_state, watchdog, last_command: None, safe: Some((SafeReason::Startup, Duration::ZERO)), last_tick: None, hand_failing: false }
    }

    /// A new watchdog timeout, from the next tick on, for the command in force too (the daemon's
    /// automatic timeout after a model reload changes the engine's time per window).
    pub fn set_watchdog(&mut self, watchdog: Duration) {
        self.watchdog = watchdog;
    }

    /// The watchdog timeout in force.
    pub fn watchdog(&self) -> Duration {
        self.watchdog
    }

    /// The safe state in force, with its reason, if any.
    pub fn safe(&self) -> Option<SafeReason> {
        self.safe.map(|(r, _)| r)
    }

    /// A fresh command at time `now`. Non-finite commands are refused and also put the hand in
    /// the safe state. A valid command after the fault leaves the safe state; while the hand
    /// has not answered since it failed, commands are refused ([`LimitError::HandFailing`]).
    pub fn command(&mut self, target: [f32; 5], now: Duration) -> Result<(), LimitError> {
        if let Some((finger, &value)) = target.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            self.fault(now);
            return Err(LimitError::NonFinite { finger, value });
        }
        if self.hand_failing {
            return Err(LimitError::HandFailing);
        }
        self.last_command = Some((now, target));
        // A command leaves the safe state only if it is newer than the fault.
        match self.safe {
            Some((SafeReason::Startup, _)) => self.safe = None,
            Some((_, since)) if now > since => self.safe = None,
            _ => {}
        }
        Ok(())
    }

    /// A fault reported at `now`: enter the safe state.
    pub fn fault(&mut self, now: Duration) {
        self.safe = Some((SafeReason::Fault, now));
        self.last_command = None;
    }

    /// The hand itself failed at `now` (a write or a read-back: a bus error, a sensor outside
    /// its calibration): the safe state, and no command leaves it until [`Supervisor::hand_answered`].
    /// A fault that lasts is not cleared by the next command, which would step the output
    /// toward it once a command between two failed reads.
    pub fn hand_failed(&mut self, now: Duration) {
        self.fault(now);
        self.hand_failing = true;
    }

    /// The hand was written and read back at `now`: after a failure, commands newer than `now`
    /// may leave the safe state again.
    pub fn hand_answered(&mut self, now: Duration) {
        if self.hand_failing {
            self.hand_failing = false;
            self.safe = Some((SafeReason::Fault, now));
        }
    }

    /// Whether the hand has failed and not answered since.
    pub fn hand_failing(&self) -> bool {
        self.hand_failing
    }

    /// Advances the limiter to `now` and returns the output to send to the actuators.
    pub fn tick(&mut self, now: Duration) -> [f32; 5] {
        let dt = match self.last_tick {
            Some(t) if now > t => now - t,
            Some(_) => return self.limiter.output(),
            None => Duration::from_millis(1),
        };
        self.last_tick = Some(now);
        if let Some((at, _)) = self.last_command {
            if self.safe.is_none() && now.saturating_sub(at) > self.watchdog {
                self.safe = Some((SafeReason::Watchdog, now));
                self.last_command = None;
            }
        }
        let target = match (self.safe, self.last_command) {
            (None, Some((_, t))) => t,
            _ => match self.safe_state {
                SafeState::Relax => [0.0; 5],
                SafeState::Hold => self.limiter.output(),
            },
        };
        // Targets here are finite (checked in `command`) and dt > 0.
        self.limiter.step(target, dt).unwrap_or_else(|_| self.limiter.output())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn limiter_reaches_target_without_overshoot() {
        let mut l = Limiter::new(LimiterConfig::default(), [0.0; 5]).unwrap();
        let mut out = [0.0; 5];
        for _ in 0..1000 {
            out = l.step([1.0, 0.5, 0.0, 2.0, -1.0], MS * 10).unwrap();
        }
        assert_eq!(out, [1.0, 0.5, 0.0, 1.0, 0.0]);
        assert!(l.step([f32::NAN; 5], MS).is_err());
        assert!(Limiter::new(LimiterConfig { max_rate: 0.0, max_accel: 1.0 }, [0.0; 5]).is_err());
    }

    #[test]
    fn a_new_watchdog_applies_to_the_command_in_force() {
        let ms = Duration::from_millis;
        let mut s = Supervisor::new(Limiter::new(LimiterConfig::default(), [0.0; 5]).unwrap(), SafeState::Relax, ms(200));
        s.command([1.0; 5], ms(0)).unwrap();
        s.tick(ms(100));
        assert_eq!(s.safe(), None, "within the 200 ms watchdog");
        s.set_watchdog(ms(50));
        assert_eq!(s.watchdog(), ms(50));
        s.tick(ms(110));
        assert_eq!(s.safe(), Some(SafeReason::Watchdog), "110 ms after the command, past the new 50 ms");
    }

    #[test]
    fn watchdog_and_faults_enter_the_safe_state_and_only_a_fresh_command_leaves_it() {
        let l = Limiter::new(LimiterConfig { max_rate: 100.0, max_accel: 1e5 }, [0.0; 5]).unwrap();
        let mut s = Supervisor::new(l, SafeState::Relax, MS * 50);
        assert_eq!(s.safe(), Some(SafeReason::Startup));
        s.command([1.0; 5], Duration::ZERO).unwrap();
        assert_eq!(s.safe(), None);
        let mut t = 0;
        for _ in 0..20 {
            t += 1;
            s.tick(MS * t);
        }
        assert!(s.tick(MS * 21)[0] > 0.9);
        // No command for > 50 ms: watchdog, relax toward 0.
        let out = s.tick(MS * 80);
        assert_eq!(s.safe(), Some(SafeReason::Watchdog));
        for k in 81..200 {
            s.tick(MS * k);
        }
        assert_eq!(s.tick(MS * 200), [0.0; 5]);
        assert!(out[0] <= 1.0);
        // A fresh command leaves it.
        s.command([0.5; 5], MS * 201).unwrap();
        assert_eq!(s.safe(), None);
        // A fault enters it; a NaN command is refused and is a fault too.
        s.fault(MS * 210);
        assert_eq!(s.safe(), Some(SafeReason::Fault));
        assert!(s.command([f32::NAN; 5], MS * 211).is_err());
        assert_eq!(s.safe(), Some(SafeReason::Fault));
        s.command([0.5; 5], MS * 212).unwrap();
        assert_eq!(s.safe(), None);
    }

    /// A hand whose read-back fails on every period (while its DAC writes succeed) stays in the
    /// safe state however many commands arrive; the first period it answers, the next command
    /// moves it again.
    #[test]
    fn a_failing_hand_stays_safe_until_it_answers() {
        let ms = Duration::from_millis;
        let mut s = Supervisor::new(Limiter::new(LimiterConfig::default(), [0.0; 5]).unwrap(), SafeState::Relax, ms(200));
        s.command([1.0; 5], ms(0)).unwrap();
        let mut out = [0.0; 5];
        for k in 1..=100 {
            out = s.tick(ms(k));
        }
        assert!(out[0] > 0.1, "{out:?}");
        // From 100 ms on the hand fails every 5 ms period; commands come every 10 ms.
        s.hand_failed(ms(100));
        for k in (105..=1000).step_by(5) {
            if k % 10 == 0 {
                assert_eq!(s.command([1.0; 5], ms(k)), Err(LimitError::HandFailing));
            }
            out = s.tick(ms(k));
            assert_eq!(s.safe(), Some(SafeReason::Fault));
            s.hand_failed(ms(k));
        }
        assert_eq!(out, [0.0; 5], "relaxed while the hand failed");
        assert!(s.hand_failing());
        // It answers at 1005 ms: a command from then on moves it.
        s.hand_answered(ms(1005));
        assert!(!s.hand_failing());
        assert_eq!(s.safe(), Some(SafeReason::Fault), "still safe until a newer command");
        s.command([1.0; 5], ms(1010)).unwrap();
        assert_eq!(s.safe(), None);
        assert!(s.tick(ms(1050))[0] > 0.0);
        // An answer without a failure before it changes nothing.
        s.hand_answered(ms(1055));
        assert_eq!(s.safe(), None);
    }

    #[test]
    fn hold_keeps_the_last_output() {
        let l = Limiter::new(LimiterConfig { max_rate: 100.0, max_accel: 1e5 }, [0.0; 5]).unwrap();
        let mut s = Supervisor::new(l, SafeState::Hold, MS * 20);
        s.command([0.7; 5], MS).unwrap();
        for k in 2..15 {
            s.tick(MS * k);
        }
        let held = s.tick(MS * 15);
        s.fault(MS * 16);
        for k in 17..100 {
            assert_eq!(s.tick(MS * k), held);
        }
    }
}
