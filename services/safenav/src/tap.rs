//! Type-erased subscribers, so tools can work on "every topic" or "the topic named X".

use crate::json::ToJson;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use ipc_types::topics::{self, Message, TopicInfo};
use ipc_types::*;
use safenav_runtime::ipc::{Ipc, IpcError, Received, Subscriber, Svc};

/// A subscriber of some topic.
pub trait Tap {
    fn info(&self) -> &'static TopicInfo;
    fn listener(&self) -> &Listener<Svc>;
    /// Every pending valid message, with its header and a JSON view on demand.
    fn drain(&self, f: &mut dyn FnMut(&Header, &dyn ToJson)) -> Result<Received, IpcError>;
}

struct Typed<M: Message + ToJson>(Subscriber<M>);

impl<M: Message + ToJson> Tap for Typed<M> {
    fn info(&self) -> &'static TopicInfo {
        topics::find(M::TOPIC).expect("every Message is listed in topics::ALL")
    }
    fn listener(&self) -> &Listener<Svc> {
        self.0.listener()
    }
    fn drain(&self, f: &mut dyn FnMut(&Header, &dyn ToJson)) -> Result<Received, IpcError> {
        self.0.receive_each(|m| f(m.header(), m))
    }
}

fn typed<M: Message + ToJson>(ipc: &Ipc) -> Result<Box<dyn Tap>, IpcError> {
    Ok(Box::new(Typed(ipc.subscriber::<M>()?)))
}

/// A subscriber for the topic named `name` (short or full name).
pub fn open(ipc: &Ipc, name: &str) -> Option<Result<Box<dyn Tap>, IpcError>> {
    let info = topics::find(name)?;
    ipc_types::with_topic!(info.short, M => typed::<M>(ipc))?.into()
}

/// A topic's ports: the node id (as `UniqueNodeId` displays it) of each publisher, and how
/// many subscribers.
#[derive(Debug, Clone, Default)]
pub struct Ports {
    pub publisher_nodes: Vec<String>,
    pub subscribers: usize,
}

/// Whether the topic exists, and its ports (without creating it).
pub fn ports(ipc: &Ipc, info: &TopicInfo) -> Option<Ports> {
    fn probe<M: Message>(ipc: &Ipc) -> Option<Ports> {
        use iceoryx2::service::port_factory::PortFactory;
        let name = ServiceName::new(M::TOPIC).ok()?;
        let svc = ipc.node().service_builder(&name).publish_subscribe::<M>().open().ok()?;
        let d = svc.dynamic_config();
        let mut publisher_nodes = Vec::new();
        d.list_publishers(|p| {
            publisher_nodes.push(p.node_id.to_string());
            CallbackProgression::Continue
        });
        Some(Ports { publisher_nodes, subscribers: d.number_of_subscribers() })
    }
    ipc_types::with_topic!(info.short, M => probe::<M>(ipc)).flatten()
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_listed_topic_has_a_type() {
        for t in ipc_types::topics::ALL {
            assert!(
                ipc_types::with_topic!(t.short, M => core::mem::size_of::<M>() == t.size) == Some(true),
                "{}",
                t.short
            );
        }
    }
}

/// Why [`pump`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PumpEnd {
    TimeUp,
    Signal,
    /// The callback asked to stop.
    Done,
}

/// Sleeps in one WaitSet on every tap's listener and hands each valid message to `on`
/// (tap index, header, message) until `duration` has passed, a signal arrives, or `on`
/// returns `false`. With `live_only`, messages stamped before the call are skipped: a late
/// joiner's history sample arrives with the publisher's next send and is not live traffic.
pub fn pump(
    ipc: &Ipc,
    taps: &[Box<dyn Tap>],
    shutdown: &safenav_runtime::shutdown::Shutdown,
    duration: std::time::Duration,
    live_only: bool,
    mut on: impl FnMut(usize, &Header, &dyn ToJson) -> bool,
) -> Result<PumpEnd, Box<dyn std::error::Error>> {
    let start = std::time::Instant::now();
    let since_ns = if live_only { ipc_types::now_ns() } else { 0 };
    let ws = ipc.waitset()?;
    let guards: Vec<_> = taps
        .iter()
        .map(|t| ws.attach_notification(t.listener()))
        .collect::<Result<_, _>>()
        .map_err(|e| format!("attaching listeners: {e:?}"))?;
    let _sig = ws.attach_notification(shutdown).map_err(|e| format!("attaching signals: {e:?}"))?;
    let mut pending = vec![true; taps.len()];
    loop {
        for (i, t) in taps.iter().enumerate() {
            if !std::mem::take(&mut pending[i]) {
                continue;
            }
            let mut go_on = true;
            t.drain(&mut |h, m| go_on = go_on && (h.stamp_ns < since_ns || on(i, h, m)))?;
            if !go_on {
                return Ok(PumpEnd::Done);
            }
        }
        if shutdown.requested().is_some() {
            return Ok(PumpEnd::Signal);
        }
        let Some(left) = duration.checked_sub(start.elapsed()) else {
            return Ok(PumpEnd::TimeUp);
        };
        ws.wait_and_process_once_with_timeout(
            |id| {
                for (i, g) in guards.iter().enumerate() {
                    pending[i] |= id.has_event_from(g);
                }
                CallbackProgression::Continue
            },
            left,
        )
        .map_err(|e| format!("waiting: {e:?}"))?;
        shutdown.drain();
    }
}
