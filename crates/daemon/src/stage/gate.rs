//! The start gate: every stage makes its ports, then waits here until the daemon has opened
//! the hand. iceoryx2 writes each segment whole when a port is made (publisher data, the
//! connections, the event buffers), so once every port exists a full /dev/shm can no longer
//! fault the daemon; a fill before that ends the start before the hand is opened.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// Stages that have made their ports, and whether the gate is open.
#[derive(Debug, Default)]
pub struct Gate {
    state: Mutex<(usize, bool)>,
    changed: Condvar,
}

impl Gate {
    /// Called by a stage once its ports exist: waits until the gate opens (true) or `stop` is
    /// set first (false: the start failed, the stage returns without running).
    pub fn pass(&self, stop: &AtomicBool) -> bool {
        let Ok(mut s) = self.state.lock() else { return false };
        s.0 += 1;
        self.changed.notify_all();
        while !s.1 {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            s = match self.changed.wait_timeout(s, super::IDLE_WAIT) {
                Ok((s, _)) => s,
                Err(_) => return false,
            };
        }
        true
    }

    /// Waits until `stages` stages have made their ports. `failed` is asked between waits (a
    /// stage that failed making its ports never arrives); after `limit` the start is refused.
    pub fn wait_ready(&self, stages: usize, failed: impl Fn() -> Option<String>, limit: Duration) -> anyhow::Result<()> {
        let until = Instant::now() + limit;
        let mut s = self.state.lock().map_err(|_| anyhow::anyhow!("the start gate's lock is poisoned"))?;
        while s.0 < stages {
            if let Some(f) = failed() {
                anyhow::bail!("{f}");
            }
            let now = Instant::now();
            if now >= until {
                anyhow::bail!("{} of {stages} stages made their ports within {:.0} s", s.0, limit.as_secs_f64());
            }
            s = self.changed.wait_timeout(s, (until - now).min(super::IDLE_WAIT)).map_err(|_| anyhow::anyhow!("the start gate's lock is poisoned"))?.0;
        }
        Ok(())
    }

    /// Lets every waiting stage run.
    pub fn open(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.1 = true;
        }
        self.changed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn stages_wait_until_the_gate_opens_and_a_stop_releases_them_without_running() {
        let gate = Arc::new(Gate::default());
        let stop = Arc::new(AtomicBool::new(false));
        let ran = Arc::new(AtomicBool::new(false));
        let h = {
            let (gate, stop, ran) = (Arc::clone(&gate), Arc::clone(&stop), Arc::clone(&ran));
            std::thread::spawn(move || {
                if gate.pass(&stop) {
                    ran.store(true, Ordering::SeqCst);
                }
            })
        };
        gate.wait_ready(1, || None, Duration::from_secs(5)).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        assert!(!ran.load(Ordering::SeqCst), "a stage ran before the gate opened");
        gate.open();
        h.join().unwrap();
        assert!(ran.load(Ordering::SeqCst));

        let gate = Arc::new(Gate::default());
        let h = {
            let (gate, stop) = (Arc::clone(&gate), Arc::new(AtomicBool::new(false)));
            let s2 = Arc::clone(&stop);
            let h = std::thread::spawn(move || gate.pass(&s2));
            std::thread::sleep(Duration::from_millis(30));
            stop.store(true, Ordering::SeqCst);
            h
        };
        assert!(!h.join().unwrap(), "a stopped start must not let the stage run");
    }

    #[test]
    fn a_stage_that_never_arrives_is_named_or_timed_out() {
        let gate = Gate::default();
        let e = gate.wait_ready(1, || Some("hand stage failed: no port".into()), Duration::from_secs(5)).unwrap_err();
        assert!(e.to_string().contains("hand stage failed"), "{e}");
        let e = gate.wait_ready(2, || None, Duration::from_millis(60)).unwrap_err();
        assert!(e.to_string().contains("0 of 2 stages"), "{e}");
    }
}
