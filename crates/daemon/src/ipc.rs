//! The daemon's iceoryx2 plumbing: nodes, services, ports, and the trust rule for what a stage
//! accepts.
//!
//! Every internal edge of the pipeline (`raw` -> inference, `prediction` -> decision,
//! `command` -> hand) has exactly one trusted publisher: the port the upstream stage of this
//! daemon created. The upstream stage registers its publisher id in [`Trust`]; the downstream
//! stage reads through an [`Inbox`], which drops (and counts) every sample whose header names
//! another publisher, before its payload is looked at. Other processes may subscribe to
//! everything; nothing they publish reaches the hand.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;
use std::time::Duration;

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::topic::Topic;

/// The wake-up event factory paired with a data service.
pub type EventFactory<S> = iceoryx2::service::port_factory::event::PortFactory<S>;

/// The iceoryx2 configuration every process of the project uses (daemon, recorder, control):
/// files carry a per-user prefix and live under a per-user root directory, so that another
/// user's processes neither collide with this user's daemons nor can pre-create their files
/// (see `shm::check_shared_memory`).
pub fn iceoryx2_config() -> anyhow::Result<iceoryx2::config::Config> {
    use iceoryx2_bb_container::semantic_string::SemanticString;
    let uid = crate::os::uid();
    let mut c = iceoryx2::config::Config::default();
    let prefix = format!("iox2_emg{uid}_");
    c.global.prefix = iceoryx2_bb_system_types::file_name::FileName::new(prefix.as_bytes()).map_err(|e| anyhow::anyhow!("iceoryx2 prefix {prefix}: {e:?}"))?;
    let root = crate::os::private_runtime_dir()?;
    let mut root = root.display().to_string();
    root.push('/');
    c.global.set_root_path(&iceoryx2_bb_system_types::path::Path::new(root.as_bytes()).map_err(|e| anyhow::anyhow!("iceoryx2 root path {root}: {e:?}"))?);
    Ok(c)
}

/// A node with the project's configuration. iceoryx2's own signal handling is off: the daemon
/// handles SIGINT / SIGTERM / SIGHUP itself (`os::signals`).
pub fn node<S: Service>() -> anyhow::Result<Node<S>> {
    let cfg = iceoryx2_config()?;
    crate::shm::check_management_segment()?;
    NodeBuilder::new().config(&cfg).signal_handling_mode(SignalHandlingMode::Disabled).create::<S>().map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}{}", crate::shm::management_segments_note()))
}

/// Service name `emg_hand/<instance>/<leaf>`.
pub fn service_name(instance: &str, leaf: &str) -> anyhow::Result<ServiceName> {
    let name = format!("emg_hand/{instance}/{leaf}");
    ServiceName::new(&name).map_err(|e| anyhow::anyhow!("service name {name}: {e:?}"))
}

/// How a port factory is obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Open {
    /// The daemon claims the service: it must not exist yet (another daemon holds the instance
    /// otherwise).
    Create,
    /// A stage or another process joins a service that exists.
    Existing,
}

/// Creates a service for this daemon: it must not exist yet (another daemon holds the instance
/// otherwise), with `publishers` publisher slots, 8 subscribers (recorders, monitors) and room
/// for `buffer` messages per subscriber (each subscriber asks for its own, up to that).
pub fn create<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<S>, instance: &str, leaf: &str, buffer: usize, publishers: usize) -> anyhow::Result<PortFactory<S, T, ()>> {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError;
    node.service_builder(&service_name(instance, leaf)?)
        .publish_subscribe::<T>()
        .max_publishers(publishers)
        .max_subscribers(8)
        .subscriber_max_buffer_size(buffer)
        .enable_safe_overflow(true)
        .create()
        .map_err(|e| match e {
            PublishSubscribeCreateError::AlreadyExists => {
                anyhow::anyhow!("service emg_hand/{instance}/{leaf} already exists: another daemon holds instance {instance:?} (stop it, or start this one with --instance NAME)")
            }
            e => anyhow::anyhow!("creating service emg_hand/{instance}/{leaf}: {e:?}"),
        })
}

/// Opens a service of a running daemon (a stage of it, or another process).
pub fn open<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(node: &Node<S>, instance: &str, leaf: &str, buffer: usize, how: Open) -> anyhow::Result<PortFactory<S, T, ()>> {
    match how {
        Open::Create => create(node, instance, leaf, buffer, 1),
        Open::Existing => node
            .service_builder(&service_name(instance, leaf)?)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(buffer)
            .open()
            .map_err(|e| anyhow::anyhow!("service emg_hand/{instance}/{leaf} (is a daemon running on instance {instance:?}?): {e:?}")),
    }
}

/// Creates `T`'s service for this daemon (see [`create`]), with the topic's publishers and the
/// observer's buffer as the largest a subscriber may ask for.
pub fn create_topic<S: Service, T: Topic>(node: &Node<S>, instance: &str) -> anyhow::Result<PortFactory<S, T::Payload, ()>> {
    create::<S, T::Payload>(node, instance, T::LEAF, T::OBSERVER_BUFFER, T::PUBLISHERS)
}

/// Opens `T`'s service of a running daemon, for a subscriber of `buffer` messages.
pub fn open_topic<S: Service, T: Topic>(node: &Node<S>, instance: &str, buffer: usize) -> anyhow::Result<PortFactory<S, T::Payload, ()>> {
    open::<S, T::Payload>(node, instance, T::LEAF, buffer, Open::Existing)
}

/// `T`'s wake-up event (a topic with `READY`).
pub fn topic_ready<S: Service, T: Topic>(node: &Node<S>, instance: &str, how: Open) -> anyhow::Result<EventFactory<S>> {
    debug_assert!(T::READY, "{} has no wake-up event", T::LEAF);
    open_event(node, instance, T::LEAF, how)
}

/// The wake-up event paired with a data service, `emg_hand/<instance>/<leaf>_ready`: publishers
/// notify it after sending, so that a stage blocks until it has input instead of polling (a
/// polling thread wakes thousands of times a second and takes a core from the engine's workers).
pub fn open_event<S: Service>(node: &Node<S>, instance: &str, leaf: &str, how: Open) -> anyhow::Result<EventFactory<S>> {
    let name = service_name(instance, &format!("{leaf}_ready"))?;
    let b = node.service_builder(&name).event();
    match how {
        // One notifier: the stage that publishes the paired data (a second one would let
        // another process wake the stages behind it at will, the hand stage's loop included).
        Open::Create => {
            b.max_notifiers(1).max_listeners(8).create().map_err(|e| anyhow::anyhow!("creating event service emg_hand/{instance}/{leaf}_ready (another daemon on instance {instance:?}?): {e:?}"))
        }
        Open::Existing => b.open().map_err(|e| anyhow::anyhow!("event service emg_hand/{instance}/{leaf}_ready (is a daemon running on instance {instance:?}?): {e:?}")),
    }
}

/// A notifier on an event service.
pub fn notifier<S: Service>(f: &EventFactory<S>) -> anyhow::Result<Notifier<S>> {
    f.notifier_builder().create().map_err(|e| anyhow::anyhow!("notifier: {e:?}"))
}

/// A listener on an event service.
pub fn listener<S: Service>(f: &EventFactory<S>) -> anyhow::Result<Listener<S>> {
    f.listener_builder().create().map_err(|e| anyhow::anyhow!("listener: {e:?}"))
}

/// Blocks until the paired publisher notifies or `timeout` passes. A signal that interrupts
/// the wait (SIGHUP for a reload, SIGCONT after SIGSTOP, ...) is a spurious wake-up, not an
/// error: the caller looks at its inputs and its stop flag and waits again.
///
/// A timeout under 1 us returns at once: iceoryx2's socket listeners pass whole microseconds to
/// `SO_RCVTIMEO`, where zero means forever, and the hand stage's watchdog must still run.
pub fn wait<S: Service>(l: &Listener<S>, timeout: Duration) -> anyhow::Result<()> {
    use iceoryx2::port::listener::ListenerWaitError;
    if timeout < Duration::from_micros(1) {
        return Ok(());
    }
    match l.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(anyhow::anyhow!("wait: {e:?}")),
    }
}

/// Wakes the listeners of an event service.
pub fn notify<S: Service>(n: &Notifier<S>) -> anyhow::Result<()> {
    n.notify().map_err(|e| anyhow::anyhow!("notify: {e:?}"))?;
    Ok(())
}

/// A publisher on a data service.
pub fn publisher<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PortFactory<S, T, ()>) -> anyhow::Result<Publisher<S, T, ()>> {
    f.publisher_builder().create().map_err(|e| anyhow::anyhow!("publisher: {e:?}"))
}

/// A subscriber on a data service.
pub fn subscriber<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(f: &PortFactory<S, T, ()>, buffer: usize) -> anyhow::Result<Subscriber<S, T, ()>> {
    f.subscriber_builder().buffer_size(buffer).create().map_err(|e| anyhow::anyhow!("subscriber: {e:?}"))
}

/// A stage's publisher on `T`.
pub fn topic_publisher<S: Service, T: Topic>(node: &Node<S>, instance: &str) -> anyhow::Result<Publisher<S, T::Payload, ()>> {
    publisher(&open_topic::<S, T>(node, instance, T::STAGE_BUFFER)?)
}

/// A stage's subscriber on `T`, with the topic's small stage buffer.
pub fn stage_subscriber<S: Service, T: Topic>(node: &Node<S>, instance: &str) -> anyhow::Result<Subscriber<S, T::Payload, ()>> {
    subscriber(&open_topic::<S, T>(node, instance, T::STAGE_BUFFER)?, T::STAGE_BUFFER)
}

/// An observer's subscriber on `T` (live view, recorder, LSL outlets), with the observer buffer.
pub fn observer_subscriber<S: Service, T: Topic>(node: &Node<S>, instance: &str) -> anyhow::Result<Subscriber<S, T::Payload, ()>> {
    subscriber(&open_topic::<S, T>(node, instance, T::OBSERVER_BUFFER)?, T::OBSERVER_BUFFER).map_err(|e| anyhow::anyhow!("{}: {e}", T::LEAF))
}

/// Connects `ports` (publishers, notifiers) to every port of their services now, making the
/// shared memory of each connection: iceoryx2 connects a publisher to a subscriber made after it
/// only at its next send. Called at the start gate, before the hand is opened ([`crate::stage::Gate`]).
pub fn connect(ports: &[&dyn iceoryx2::port::update_connections::UpdateConnections]) -> anyhow::Result<()> {
    for p in ports {
        p.update_connections().map_err(|e| anyhow::anyhow!("connecting a stage's ports to the others (is /dev/shm full? df -h /dev/shm): {e:?}"))?;
    }
    Ok(())
}

/// Samples loaned from iceoryx2 by all stages. iceoryx2 0.10's `loan_uninit` makes one heap
/// allocation per sample (its per-sample shared state; measured: 100 loans, 100 allocations,
/// for both `local` and `ipc` services); `tests/steady_state_alloc.rs` checks that the stages
/// add nothing beyond that.
pub static LOANS: AtomicU64 = AtomicU64::new(0);

/// Loans a sample, writes `v`, sends it.
pub fn send<S: Service, T: std::fmt::Debug + ZeroCopySend + 'static>(p: &Publisher<S, T, ()>, v: T) -> anyhow::Result<()> {
    LOANS.fetch_add(1, Ordering::Relaxed);
    let s = p.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
    s.write_payload(v).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(())
}

/// The one trusted publisher of each internal edge, registered by the stage that created it.
#[derive(Debug, Default)]
pub struct Trust {
    /// The source stage's `raw` publisher.
    pub raw: OnceLock<UniquePublisherId>,
    /// The inference stage's `prediction` publisher.
    pub prediction: OnceLock<UniquePublisherId>,
    /// The decision stage's `command` publisher.
    pub command: OnceLock<UniquePublisherId>,
    /// The decision stage's `vote` publisher (read by the LSL outlets).
    pub vote: OnceLock<UniquePublisherId>,
    /// Samples dropped because another publisher sent them.
    pub foreign: AtomicU64,
    /// Samples from the trusted publisher whose contents failed validation.
    pub invalid: AtomicU64,
    /// The last foreign publisher seen (its id's low 64 bits), for the health service.
    pub last_foreign: AtomicU64,
}

impl Trust {
    /// Messages rejected so far (foreign and invalid).
    pub fn rejected(&self) -> u64 {
        self.foreign.load(Ordering::Relaxed) + self.invalid.load(Ordering::Relaxed)
    }
}

/// What came out of an [`Inbox`].
#[derive(Debug)]
pub enum Received<T> {
    /// A valid payload from the trusted publisher.
    Valid(T),
    /// A payload from the trusted publisher that failed validation (the reason).
    Invalid(&'static str),
}

/// A subscriber that accepts samples only from one trusted publisher and only when `validate`
/// passes; foreign samples are dropped and counted without being read.
#[derive(Debug)]
pub struct Inbox<'t, S: Service, T: std::fmt::Debug + ZeroCopySend + Copy + 'static> {
    sub: Subscriber<S, T, ()>,
    trusted: &'t OnceLock<UniquePublisherId>,
    trust: &'t Trust,
}

impl<'t, S: Service, T: std::fmt::Debug + ZeroCopySend + Copy + 'static> Inbox<'t, S, T> {
    /// Wraps `sub`, trusting the publisher registered in `trusted`.
    pub fn new(sub: Subscriber<S, T, ()>, trusted: &'t OnceLock<UniquePublisherId>, trust: &'t Trust) -> Self {
        Inbox { sub, trusted, trust }
    }

    /// The next sample from the trusted publisher, checked by `validate` (which returns the
    /// reason a payload is unusable); foreign samples are skipped. `None` when nothing is left.
    pub fn receive(&self, validate: impl Fn(&T) -> Result<(), &'static str>) -> anyhow::Result<Option<Received<T>>> {
        loop {
            let Some(s) = self.sub.receive().map_err(|e| anyhow::anyhow!("receive: {e:?}"))? else { return Ok(None) };
            let from = s.header().publisher_id();
            if self.trusted.get() != Some(&from) {
                self.trust.foreign.fetch_add(1, Ordering::Relaxed);
                self.trust.last_foreign.store(from.value() as u64, Ordering::Relaxed);
                continue;
            }
            let v = *s;
            return Ok(Some(match validate(&v) {
                Ok(()) => Received::Valid(v),
                Err(why) => {
                    self.trust.invalid.fetch_add(1, Ordering::Relaxed);
                    Received::Invalid(why)
                }
            }));
        }
    }

    /// Whether another sample is already waiting (from any publisher: a foreign one is only
    /// skipped by [`Inbox::receive`]).
    pub fn has_more(&self) -> anyhow::Result<bool> {
        self.sub.has_samples().map_err(|e| anyhow::anyhow!("has_samples: {e:?}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::payload::Command;

    fn command(fingers: [f32; 5]) -> Command {
        Command { window_seq: 1, ingest_ns: 0, published_ns: 0, stream_ns: 0, fingers, fault: 0 }
    }

    /// Waits of every length up to a few ms return by themselves with nobody notifying, on both
    /// kinds of service (a sub-microsecond one used to block forever).
    fn short_waits_return<S: Service>(kind: &str) {
        let node = NodeBuilder::new().create::<S>().unwrap();
        let inst = format!("wait_test_{kind}_{}", std::process::id());
        let f = open_event::<S>(&node, &inst, "raw", Open::Create).unwrap();
        let l = listener(&f).unwrap();
        for ns in [0u64, 1, 300, 999, 1_000, 1_500, 2_000_000] {
            let t = std::time::Instant::now();
            wait(&l, Duration::from_nanos(ns)).unwrap();
            assert!(t.elapsed() < Duration::from_secs(2), "{kind}: a {ns} ns wait took {:?}", t.elapsed());
        }
    }

    #[test]
    fn a_wait_shorter_than_a_microsecond_does_not_block() {
        // On a thread: the failure mode is a wait that never returns, which must fail the test
        // rather than hang the suite.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            short_waits_return::<local::Service>("local");
            short_waits_return::<iceoryx2::service::ipc::Service>("ipc");
            let _ = tx.send(());
        });
        assert!(rx.recv_timeout(Duration::from_secs(30)).is_ok(), "a short wait on a listener did not return (or panicked)");
    }

    #[test]
    fn an_inbox_reads_only_its_trusted_publisher_and_counts_the_rest() {
        let node = NodeBuilder::new().create::<local::Service>().unwrap();
        // Two publisher slots, so that a forger gets a port at all (the daemon's services have
        // one): the trust rule alone must keep its samples out.
        let f = create::<local::Service, Command>(&node, "inbox_test", "command", 16, 2).unwrap();
        let (ours, forger) = (publisher(&f).unwrap(), publisher(&f).unwrap());
        let trust = Trust::default();
        trust.command.set(ours.id()).unwrap();
        let inbox = Inbox::new(subscriber(&f, 16).unwrap(), &trust.command, &trust);
        send(&forger, command([1.0; 5])).unwrap();
        send(&ours, command([0.25; 5])).unwrap();
        send(&forger, command([1.0; 5])).unwrap();
        send(&ours, command([f32::NAN; 5])).unwrap();
        let mut got = Vec::new();
        while let Some(r) = inbox.receive(Command::check).unwrap() {
            got.push(r);
        }
        assert_eq!(got.len(), 2, "{got:?}");
        assert!(matches!(got[0], Received::Valid(c) if c.fingers == [0.25; 5]));
        assert!(matches!(got[1], Received::Invalid(_)));
        assert_eq!(trust.foreign.load(Ordering::Relaxed), 2);
        assert_eq!(trust.invalid.load(Ordering::Relaxed), 1);
        assert_eq!(trust.last_foreign.load(Ordering::Relaxed), forger.id().value() as u64);
        // Before the trusted publisher is registered, nothing is believed.
        let nobody = Trust::default();
        let inbox = Inbox::new(subscriber(&f, 16).unwrap(), &nobody.command, &nobody);
        send(&ours, command([0.5; 5])).unwrap();
        assert!(inbox.receive(Command::check).unwrap().is_none());
        assert_eq!(nobody.foreign.load(Ordering::Relaxed), 1);
    }
}
