//! The observer's subscriptions, made before the hand is opened.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::ipc::{observer_subscriber, topic_ready, Open};
use crate::payload::*;
use crate::topic::{Commands, HandStates, HealthReports, Predictions, Raw, Votes};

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
            raw: observer_subscriber::<S, Raw>(node, instance)?,
            pred: observer_subscriber::<S, Predictions>(node, instance)?,
            vote: observer_subscriber::<S, Votes>(node, instance)?,
            cmd: observer_subscriber::<S, Commands>(node, instance)?,
            hand: observer_subscriber::<S, HandStates>(node, instance)?,
            health: observer_subscriber::<S, HealthReports>(node, instance)?,
        };
        let raw_ready = crate::ipc::listener(&topic_ready::<S, Raw>(node, instance, Open::Existing)?)?;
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
