//! Typed iceoryx2 ports for the topics of [`ipc_types::topics`].
//!
//! Each topic is a publish-subscribe service (the data, history 1 for late joiners, safe
//! overflow so a slow consumer only loses old samples) plus an event service of the same
//! name (the wake-up). Nodes and WaitSets are created with iceoryx2's signal handling
//! disabled: [`crate::shutdown`] owns the signals.

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use ipc_types::topics::{Message, event};
use ipc_types::{Producer, SequenceCheck, ValidationError, now_ns};
use std::cell::{Cell, RefCell};
use std::fmt::Debug;

/// The iceoryx2 service flavour of every safenav process: shared memory between processes.
pub type Svc = ipc::Service;

/// An iceoryx2 operation failed; says which one and on what.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {cause}")]
pub struct IpcError {
    pub what: String,
    pub cause: String,
}

fn err(what: impl Into<String>) -> impl FnOnce(&dyn Debug) -> IpcError {
    let what = what.into();
    move |cause| IpcError { what, cause: format!("{cause:?}") }
}

macro_rules! ipc_try {
    ($e:expr, $($what:tt)+) => {
        $e.map_err(|c| err(format!($($what)+))(&c))
    };
}

/// An isolated iceoryx2 world. Processes of one stack share a domain; parallel test runs
/// each use their own. The domain becomes the prefix of every iceoryx2 file and shared
/// memory segment (varying only the root path is not enough: segments in /dev/shm carry
/// only the prefix).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Domain(String);

impl Domain {
    pub const ENV: &'static str = "SAFENAV_DOMAIN";
    pub const DEFAULT: &'static str = "safenav";
    /// Optional override of iceoryx2's root path (default `/tmp/iceoryx2/`).
    pub const ROOT_ENV: &'static str = "SAFENAV_IPC_ROOT";

    /// 1 to 32 characters of `[A-Za-z0-9_-]`.
    pub fn new(name: &str) -> Result<Self, IpcError> {
        let ok = !name.is_empty()
            && name.len() <= 32
            && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(name.to_owned()))
        } else {
            Err(IpcError {
                what: format!("domain {name:?}"),
                cause: "must be 1 to 32 characters of A-Z, a-z, 0-9, '_' or '-'".into(),
            })
        }
    }

    /// `$SAFENAV_DOMAIN`, or the default domain.
    pub fn from_env() -> Result<Self, IpcError> {
        Self::new(&std::env::var(Self::ENV).unwrap_or_else(|_| Self::DEFAULT.to_owned()))
    }

    pub fn name(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 configuration of this domain.
    pub fn iceoryx_config(&self) -> Result<iceoryx2::config::Config, IpcError> {
        let mut config = iceoryx2::config::Config::default();
        let prefix = format!("{}_", self.0);
        config.global.prefix = ipc_try!(FileName::new(prefix.as_bytes()), "domain prefix {prefix:?}")?;
        if let Ok(root) = std::env::var(Self::ROOT_ENV) {
            let root = if root.ends_with('/') { root } else { format!("{root}/") };
            let path = ipc_try!(Path::new(root.as_bytes()), "{} = {root:?}", Self::ROOT_ENV)?;
            config.global.set_root_path(&path);
        }
        Ok(config)
    }
}

/// A process's iceoryx2 node and the factory of its typed ports.
#[derive(Debug)]
pub struct Ipc {
    node: Node<Svc>,
    domain: Domain,
}

impl Ipc {
    /// Creates the node (named after the process) and reclaims what dead processes left
    /// behind, e.g. this service's previous instance after a SIGKILL.
    pub fn open(node_name: &str, domain: &Domain) -> Result<Self, IpcError> {
        let config = domain.iceoryx_config()?;
        let name = ipc_try!(NodeName::new(node_name), "node name {node_name:?}")?;
        let node = ipc_try!(
            NodeBuilder::new()
                .name(&name)
                .config(&config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<Svc>(),
            "creating node {node_name:?} in domain {:?}",
            domain.name()
        )?;
        let ipc = Self { node, domain: domain.clone() };
        ipc.cleanup_dead_nodes();
        Ok(ipc)
    }

    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// Removes the resources of dead processes; returns how many were reclaimed. Their
    /// topics' listeners then get a `NOTIFIER_DEAD` event.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        let state = self.node.try_cleanup_dead_nodes();
        if state.cleanups > 0 {
            tracing::info!(reclaimed = state.cleanups, "cleaned up dead iceoryx2 nodes");
        }
        if state.failed_cleanups > 0 {
            tracing::warn!(failed = state.failed_cleanups, "could not clean up dead iceoryx2 nodes");
        }
        state.cleanups
    }

    /// Names of the dead nodes in this domain that nobody has cleaned up yet.
    pub fn dead_nodes(&self) -> Vec<String> {
        let mut dead = Vec::new();
        let _ = Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Dead(view) = state {
                let name = view.details().as_ref().map(|d| d.name().to_string());
                dead.push(name.unwrap_or_else(|| "<unnamed>".into()));
            }
            CallbackProgression::Continue
        });
        dead
    }

    /// Names of the live nodes in this domain.
    pub fn alive_nodes(&self) -> Vec<String> {
        let mut alive = Vec::new();
        let _ = Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state {
                let name = view.details().as_ref().map(|d| d.name().to_string());
                alive.push(name.unwrap_or_else(|| "<unnamed>".into()));
            }
            CallbackProgression::Continue
        });
        alive
    }

    /// Every alive node of this domain by its id (as `UniqueNodeId` displays it): its name
    /// and process id, as "name (pid N)". Who is behind a port (`safenav topics`).
    pub fn node_owners(&self) -> std::collections::HashMap<String, String> {
        let mut who = std::collections::HashMap::new();
        let _ = Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state {
                let what = view
                    .details()
                    .as_ref()
                    .map_or_else(|| "<unnamed>".to_owned(), |d| format!("{} (pid {})", d.name(), d.process_id()));
                who.insert(view.id().to_string(), what);
            }
            CallbackProgression::Continue
        });
        who
    }

    /// A handle that finds and reclaims dead processes of this domain without borrowing
    /// the node (usable inside the event loop).
    pub fn reaper(&self) -> Reaper {
        Reaper { config: self.node.config().clone() }
    }

    /// A WaitSet for this process's event loop.
    pub fn waitset(&self) -> Result<WaitSet<Svc>, IpcError> {
        ipc_try!(
            WaitSetBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Svc>(),
            "creating WaitSet"
        )
    }

    pub fn pubsub<M: Message>(&self) -> Result<PubSubFactory<Svc, M, ()>, IpcError> {
        let q = M::QOS;
        let name = ipc_try!(ServiceName::new(M::TOPIC), "topic name {}", M::TOPIC)?;
        ipc_try!(
            self.node
                .service_builder(&name)
                .publish_subscribe::<M>()
                .history_size(q.history)
                .subscriber_max_buffer_size(q.buffer)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .max_nodes(q.max_nodes)
                .enable_safe_overflow(true)
                .open_or_create(),
            "opening topic {}",
            M::TOPIC
        )
    }

    pub fn events<M: Message>(&self) -> Result<EventFactory<Svc>, IpcError> {
        let q = M::QOS;
        let name = ipc_try!(ServiceName::new(M::TOPIC), "topic name {}", M::TOPIC)?;
        ipc_try!(
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(q.max_publishers)
                .max_listeners(q.max_subscribers)
                .max_nodes(q.max_nodes)
                .notifier_created_event(EventId::new(event::NOTIFIER_CREATED))
                .notifier_dropped_event(EventId::new(event::NOTIFIER_DROPPED))
                .notifier_dead_event(EventId::new(event::NOTIFIER_DEAD))
                .open_or_create(),
            "opening event service of topic {}",
            M::TOPIC
        )
    }

    pub fn publisher<M: Message>(&self, producer: Producer) -> Result<Publisher<M>, IpcError> {
        let pubsub = self.pubsub::<M>()?;
        let events = self.events::<M>()?;
        let publisher =
            ipc_try!(pubsub.publisher_builder().max_loaned_samples(2).create(), "creating publisher on {}", M::TOPIC)?;
        let notifier = ipc_try!(
            events.notifier_builder().default_event_id(EventId::new(event::DATA)).create(),
            "creating notifier on {}",
            M::TOPIC
        )?;
        Ok(Publisher {
            publisher,
            notifier,
            producer,
            seq: 0,
            subscribers_seen: 0,
            signer: None,
            _pubsub: pubsub,
            _events: events,
        })
    }

    pub fn subscriber<M: Message>(&self) -> Result<Subscriber<M>, IpcError> {
        let pubsub = self.pubsub::<M>()?;
        let events = self.events::<M>()?;
        let subscriber = ipc_try!(
            pubsub.subscriber_builder().buffer_size(M::QOS.buffer).history_request(M::QOS.history).create(),
            "creating subscriber on {}",
            M::TOPIC
        )?;
        let listener = ipc_try!(events.listener_builder().create(), "creating listener on {}", M::TOPIC)?;
        Ok(Subscriber {
            subscriber,
            listener,
            sequence: RefCell::new(SequenceCheck::default()),
            received: Cell::new(0),
            rejected: Cell::new(0),
            verifier: None,
            last_signed_stamp: Cell::new(0),
            foreign: Cell::new(0),
            _pubsub: pubsub,
            _events: events,
        })
    }
}

/// Finds dead nodes (processes that ended without cleaning up, e.g. SIGKILL) and removes
/// their iceoryx2 resources, which makes iceoryx2 send `NOTIFIER_DEAD` to their topics.
#[derive(Debug, Clone)]
pub struct Reaper {
    config: iceoryx2::config::Config,
}

impl Reaper {
    /// Names of the dead nodes found (and reclaimed, where possible) by this call.
    pub fn reap(&self) -> Vec<String> {
        let mut dead = Vec::new();
        let _ = Node::<Svc>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                let name = view.details().as_ref().map(|d| d.name().to_string());
                dead.push(name.unwrap_or_else(|| "<unnamed>".into()));
                if let Err(e) = view.try_remove_stale_resources() {
                    tracing::warn!("cannot reclaim a dead node's resources: {e:?}");
                }
            }
            CallbackProgression::Continue
        });
        dead
    }
}

/// A key and what signs an `M` with it (fixed for the control topics' types).
type Signer<M> = (crate::auth::Key, fn(&crate::auth::Key, &mut M));
/// A key and what checks an `M`'s tag under it.
type Verifier<M> = (crate::auth::Key, fn(&crate::auth::Key, &M) -> bool);

/// Publishes `M` on its topic and wakes the subscribers.
pub struct Publisher<M: Message> {
    publisher: IoxPublisher<Svc, M, ()>,
    notifier: Notifier<Svc>,
    producer: Producer,
    seq: u64,
    subscribers_seen: usize,
    /// Signs each message once its header is complete (the control topics).
    signer: Option<Signer<M>>,
    _pubsub: PubSubFactory<Svc, M, ()>,
    _events: EventFactory<Svc>,
}

impl<M: Message + ipc_types::auth::Signed> Publisher<M> {
    /// Every message from now on carries `key`'s tag ([`crate::auth`]); `None`: unsigned.
    pub fn signing(mut self, key: Option<crate::auth::Key>) -> Self {
        self.signer = key.map(|k| (k, (|k: &crate::auth::Key, m: &mut M| k.sign(m)) as fn(&crate::auth::Key, &mut M)));
        self
    }
}

impl<M: Message> Publisher<M> {
    /// Sends a copy of `msg` with its header completed: `seq`, `producer` and `stamp_ns`
    /// are set here; `source_stamp_ns` (when 0) defaults to the stamp; `trigger_stamp_ns` is
    /// the caller's. Returns the stamp.
    pub fn publish(&mut self, msg: &M) -> Result<u64, IpcError> {
        self.publish_with(|m| *m = *msg)
    }

    /// Like [`publish`](Self::publish), but `fill` writes the message directly into shared
    /// memory (no copy of large messages).
    pub fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<u64, IpcError> {
        let mut sample = ipc_try!(self.publisher.loan_uninit(), "loaning a sample on {}", M::TOPIC)?;
        sample.payload_mut().write(M::default());
        // SAFETY: the payload was fully initialised by the write above.
        let mut sample = unsafe { sample.assume_init() };
        let msg = sample.payload_mut();
        fill(msg);
        self.seq += 1;
        let stamp = now_ns();
        let h = msg.header_mut();
        h.seq = self.seq;
        h.producer = self.producer.code();
        h.stamp_ns = stamp;
        if h.source_stamp_ns == 0 {
            h.source_stamp_ns = stamp;
        }
        if let Some((key, sign)) = &self.signer {
            sign(key, msg);
        }
        ipc_try!(sample.send(), "sending on {}", M::TOPIC)?;
        ipc_try!(self.notifier.notify(), "notifying on {}", M::TOPIC)?;
        Ok(stamp)
    }

    /// Sends `msg` with its header exactly as given (sequence, stamps, producer): for
    /// replaying recorded data and for rogue-publisher tests. Services use `publish`.
    pub fn publish_verbatim(&mut self, msg: &M) -> Result<(), IpcError> {
        let sample = ipc_try!(self.publisher.loan_uninit(), "loaning a sample on {}", M::TOPIC)?;
        ipc_try!(sample.write_payload(*msg).send(), "sending on {}", M::TOPIC)?;
        ipc_try!(self.notifier.notify(), "notifying on {}", M::TOPIC)?;
        Ok(())
    }

    /// Delivers the history (the latest sample) to subscribers that joined since the last
    /// send. iceoryx2 does this on every send anyway; a publisher that may fall silent (a
    /// stand-in, a topic published only on change) calls this from its timer.
    pub fn deliver_history(&mut self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        let subscribers = self._pubsub.dynamic_config().number_of_subscribers();
        if subscribers > self.subscribers_seen {
            ipc_try!(self.publisher.update_connections(), "updating connections on {}", M::TOPIC)?;
            // Wake the newcomer: its history sample is waiting.
            ipc_try!(self.notifier.notify(), "notifying on {}", M::TOPIC)?;
        }
        self.subscribers_seen = subscribers;
        Ok(())
    }

    /// Messages sent so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }
}

/// What one call to [`Subscriber::receive_each`] saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Received {
    /// Valid samples handed to the callback.
    pub accepted: u32,
    /// Samples rejected by validation (logged).
    pub rejected: u32,
    /// Samples of a foreign publisher on an authenticated topic (bad tag or a replay):
    /// ignored, logged at powers of two, not validated.
    pub foreign: u32,
    /// A publisher of this topic died (iceoryx2's dead-node cleanup reported it).
    pub publisher_died: bool,
}

/// Receives `M`, validated, and exposes the listener that wakes a WaitSet.
pub struct Subscriber<M: Message> {
    subscriber: IoxSubscriber<Svc, M, ()>,
    listener: Listener<Svc>,
    // Interior mutability: a WaitSet guard borrows the listener for the whole event loop,
    // and the loop's callback must still be able to receive.
    sequence: RefCell<SequenceCheck<iceoryx2::identifiers::UniquePublisherId>>,
    received: Cell<u64>,
    rejected: Cell<u64>,
    /// Checks each sample's tag ([`crate::auth`]); `None`: every sample is taken.
    verifier: Option<Verifier<M>>,
    /// The stamp of the newest sample whose tag verified: a copy of an older one is a replay.
    last_signed_stamp: Cell<u64>,
    foreign: Cell<u64>,
    _pubsub: PubSubFactory<Svc, M, ()>,
    _events: EventFactory<Svc>,
}

impl<M: Message + ipc_types::auth::Signed> Subscriber<M> {
    /// From now on only samples that carry `key`'s tag, each stamped later than the last
    /// one taken, are taken; the rest are foreign: ignored and counted, never rejected as a
    /// broken producer's ([`Received::foreign`]). `None`: every sample is taken.
    pub fn authenticated(mut self, key: Option<crate::auth::Key>) -> Self {
        self.verifier =
            key.map(|k| (k, (|k: &crate::auth::Key, m: &M| k.verifies(m)) as fn(&crate::auth::Key, &M) -> bool));
        self
    }
}

impl<M: Message> Subscriber<M> {
    /// Samples ignored since creation because their tag did not verify or they replayed an
    /// older one.
    pub fn foreign_total(&self) -> u64 {
        self.foreign.get()
    }

    /// Whether `msg` comes from the key's holder and is newer than the last one taken.
    fn genuine(&self, msg: &M) -> bool {
        let Some((key, verifies)) = &self.verifier else { return true };
        let stamp = msg.header().stamp_ns;
        if !verifies(key, msg) || stamp <= self.last_signed_stamp.get() {
            return false;
        }
        self.last_signed_stamp.set(stamp);
        true
    }

    fn log_foreign(&self, producer: u32) {
        // Powers of two: the first, then ever more rarely, however long a flood lasts.
        let n = self.foreign.get();
        if n.is_power_of_two() {
            let producer = Producer::from_u32(producer).map_or("unknown", Producer::as_str);
            tracing::warn!(
                topic = M::TOPIC,
                claimed_producer = producer,
                foreign_total = n,
                "ignored a {} message that is not authentic (no valid tag, or a replay): a foreign publisher",
                M::SHORT
            );
        }
    }

    /// Attach this to a WaitSet; call a `receive_*` method when it fires.
    pub fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }

    /// Hands every pending valid sample to `f`, oldest first, by reference into shared
    /// memory. Invalid ones are rejected with a log line naming the field.
    pub fn receive_each(&self, mut f: impl FnMut(&M)) -> Result<Received, IpcError> {
        let mut out = Received::default();
        let _ = self.listener.try_wait(|activation| {
            if activation.id == EventId::new(event::NOTIFIER_DEAD) {
                out.publisher_died = true;
            }
        });
        loop {
            let sample = ipc_try!(self.subscriber.receive(), "receiving on {}", M::TOPIC)?;
            let Some(sample) = sample else { break };
            let publisher = sample.header().publisher_id();
            let msg: &M = &sample;
            if !self.genuine(msg) {
                self.foreign.set(self.foreign.get() + 1);
                out.foreign += 1;
                self.log_foreign(msg.header().producer);
                continue;
            }
            let verdict = msg.validate().and_then(|()| self.sequence.borrow_mut().check(publisher, msg.header().seq));
            match verdict {
                Ok(()) => {
                    self.received.set(self.received.get() + 1);
                    out.accepted += 1;
                    f(msg);
                }
                Err(e) => {
                    self.rejected.set(self.rejected.get() + 1);
                    out.rejected += 1;
                    self.log_rejection(&e, msg.header().producer);
                }
            }
        }
        Ok(out)
    }

    /// The newest valid pending sample, if any.
    pub fn receive_latest(&self) -> Result<(Option<M>, Received), IpcError> {
        let mut latest = None;
        let r = self.receive_each(|m| latest = Some(*m))?;
        Ok((latest, r))
    }

    /// Valid samples received since creation.
    pub fn accepted_total(&self) -> u64 {
        self.received.get()
    }

    /// Samples rejected since creation.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.get()
    }

    fn log_rejection(&self, e: &ValidationError, producer: u32) {
        // The first ones all, then one in a hundred: a flood must not drown the journal.
        let n = self.rejected.get();
        if n <= 10 || n.is_multiple_of(100) {
            let producer = Producer::from_u32(producer).map_or("unknown", Producer::as_str);
            tracing::warn!(topic = M::TOPIC, producer, rejected_total = n, "rejected {} message: {e}", M::SHORT);
        }
    }
}

/// Publisher and subscriber counts of a topic, for `safenav topics`.
pub fn topic_ports<M: Message>(ipc: &Ipc) -> Result<(usize, usize), IpcError> {
    let f = ipc.pubsub::<M>()?;
    Ok((f.dynamic_config().number_of_publishers(), f.dynamic_config().number_of_subscribers()))
}
