//! The observer's subscriptions, made before the hand is opened.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::ipc::{open, Open};
use crate::payload::*;

/// The observer's ports, made before it runs: the daemon makes them with every stage's, before
/// the hand is opened (`stage::Gate`).
pub struct Ports<S: Service> {
    pub(super) subs: Subs<S>,
    pub(super) raw_ready: iceoryx2::port::listener::Listener<S>,
}

impl<S: Service> std::fmt::Debug for Ports<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("monitor::Ports")
    }
}

impl<S: Service> Ports<S> {
    /// Subscribes to every service of `instance`.
    pub fn open(node: &Node<S>, instance: &str) -> anyhow::Result<Ports<S>> {
        let subs = Subs {
            raw: sub(node, instance, "raw")?,
            pred: sub(node, instance, "prediction")?,
            vote: sub(node, instance, "vote")?,
            cmd: sub(node, instance, "command")?,
            hand: sub(node, instance, "hand")?,
            health: sub(node, instance, "health")?,
        };
        let raw_ready = crate::ipc::listener(&crate::ipc::open_event(node, instance, "raw", Open::Existing)?)?;
        Ok(Ports { subs, raw_ready })
    }
}

pub(super) struct Subs<S: Service> {
    pub(super) raw: Subscriber<S, RawFrames, ()>,
    pub(super) pred: Subscriber<S, Prediction, ()>,
    pub(super) vote: Subscriber<S, Vote, ()>,
    pub(super) cmd: Subscriber<S, Command, ()>,
    pub(super) hand: Subscriber<S, HandState, ()>,
    pub(super) health: Subscriber<S, Health, ()>,
}

fn sub<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<S>, inst: &str, leaf: &str) -> anyhow::Result<Subscriber<S, T, ()>> {
    let n = crate::ipc::observer_buffer(leaf);
    open::<S, T>(node, inst, leaf, n, Open::Existing)?.subscriber_builder().buffer_size(n).create().map_err(|e| anyhow::anyhow!("subscriber {leaf}: {e:?}"))
}
