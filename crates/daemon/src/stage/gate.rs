//! The start gate: every stage makes its ports and waits here; once all have, each connects its
//! publishers and notifiers to every port ([`crate::ipc::connect`]), then waits until the
//! daemon has opened the hand. iceoryx2 writes each segment whole when it makes it (publisher
//! data, event buffers, and a connection when a publisher first connects to a subscriber: at its
//! creation for those that exist, else at its next send), so once every connection exists a full
//! /dev/shm can no longer fault the daemon; a fill before that ends the start before the hand is
//! opened.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Default)]
struct State {
    /// Stages whose ports exist.
    ready: usize,
    /// Stages whose ports are connected.
    connected: usize,
    /// Every stage's ports exist: connect.
    connect: bool,
    /// The hand is open: run.
    open: bool,
}

/// Where the stages are in the start, and whether the gate is open.
#[derive(Debug, Default)]
pub struct Gate {
    state: Mutex<State>,
    changed: Condvar,
}

impl Gate {
    /// Called by a stage once its ports exist: waits until every stage's do, calls `connect`
    /// (the stage connects its ports), then waits until the gate opens (`Ok(true)`), or until
    /// `stop` is set first (`Ok(false)`: the start failed, the stage returns without running).
    pub fn pass(&self, stop: &AtomicBool, connect: impl FnOnce() -> anyhow::Result<()>) -> anyhow::Result<bool> {
        if !self.arrive(stop, |s| s.ready += 1, |s| s.connect) {
            return Ok(false);
        }
        connect()?;
        Ok(self.arrive(stop, |s| s.connected += 1, |s| s.open))
    }

    /// Counts the caller in with `arrive`, then waits until `until` (true) or `stop` (false).
    fn arrive(&self, stop: &AtomicBool, arrive: impl FnOnce(&mut State), until: impl Fn(&State) -> bool) -> bool {
        let Ok(mut s) = self.state.lock() else { return false };
        arrive(&mut s);
        self.changed.notify_all();
        while !until(&s) {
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

    /// Waits until `stages` stages have made their ports, lets them connect, and waits until
    /// they have. `failed` is asked between waits (a stage that failed never arrives); after
    /// `limit` (for each) the start is refused.
    pub fn wait_ready(&self, stages: usize, failed: impl Fn() -> Option<String>, limit: Duration) -> anyhow::Result<()> {
        self.wait_for(stages, |s| s.ready, &failed, limit, "made their ports")?;
        if let Ok(mut s) = self.state.lock() {
            s.connect = true;
        }
        self.changed.notify_all();
        self.wait_for(stages, |s| s.connected, &failed, limit, "connected their ports")
    }

    fn wait_for(&self, stages: usize, count: impl Fn(&State) -> usize, failed: &impl Fn() -> Option<String>, limit: Duration, what: &str) -> anyhow::Result<()> {
        let until = Instant::now() + limit;
        let mut s = self.state.lock().map_err(|_| anyhow::anyhow!("the start gate's lock is poisoned"))?;
        while count(&s) < stages {
            if let Some(f) = failed() {
                anyhow::bail!("{f}");
            }
            let now = Instant::now();
            if now >= until {
                anyhow::bail!("{} of {stages} stages {what} within {:.0} s", count(&s), limit.as_secs_f64());
            }
            s = self.changed.wait_timeout(s, (until - now).min(super::IDLE_WAIT)).map_err(|_| anyhow::anyhow!("the start gate's lock is poisoned"))?.0;
        }
        Ok(())
    }

    /// Lets every waiting stage run.
    pub fn open(&self) {
        if let Ok(mut s) = self.state.lock() {
            s.open = true;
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
                let connected = AtomicBool::new(false);
                if gate
                    .pass(&stop, || {
                        connected.store(true, Ordering::SeqCst);
                        Ok(())
                    })
                    .unwrap()
                {
                    assert!(connected.load(Ordering::SeqCst), "a stage runs only after it connected its ports");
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
            let h = std::thread::spawn(move || gate.pass(&s2, || Ok(())).unwrap());
            std::thread::sleep(Duration::from_millis(30));
            stop.store(true, Ordering::SeqCst);
            h
        };
        assert!(!h.join().unwrap(), "a stopped start must not let the stage run");
    }

    #[test]
    fn no_stage_connects_before_every_stage_has_made_its_ports() {
        // Two stages: the first to arrive must not connect until the second's ports exist (a
        // connection to a port made later would be made at the first send, after the hand).
        let gate = Arc::new(Gate::default());
        let stop = Arc::new(AtomicBool::new(false));
        let second_made = Arc::new(AtomicBool::new(false));
        let first = {
            let (gate, stop, second_made) = (Arc::clone(&gate), Arc::clone(&stop), Arc::clone(&second_made));
            std::thread::spawn(move || {
                gate.pass(&stop, || {
                    assert!(second_made.load(Ordering::SeqCst), "connected before every port existed");
                    Ok(())
                })
                .unwrap()
            })
        };
        std::thread::sleep(Duration::from_millis(50));
        let second = {
            let (gate, stop, second_made) = (Arc::clone(&gate), Arc::clone(&stop), Arc::clone(&second_made));
            std::thread::spawn(move || {
                second_made.store(true, Ordering::SeqCst);
                gate.pass(&stop, || Ok(())).unwrap()
            })
        };
        gate.wait_ready(2, || None, Duration::from_secs(5)).unwrap();
        gate.open();
        assert!(first.join().unwrap() && second.join().unwrap());
        // A stage whose connecting fails fails its start.
        let gate = Gate::default();
        let e = std::thread::scope(|s| {
            let h = s.spawn(|| gate.pass(&AtomicBool::new(false), || anyhow::bail!("no room for a connection")));
            gate.wait_ready(1, || None, Duration::from_millis(200)).unwrap_err();
            h.join().unwrap().unwrap_err()
        });
        assert!(e.to_string().contains("no room"), "{e}");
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
