//! Service (topic) names, the payload type on each, and its quality of service.
//!
//! Every topic is an iceoryx2 publish-subscribe service plus an event service of the same
//! name: the publisher sends, then notifies; consumers sleep in a WaitSet on the listener.

use crate::messages::*;
use crate::validate::Validate;
use iceoryx2::prelude::ZeroCopySend;

/// Event ids on a topic's event service.
pub mod event {
    /// A new sample was published.
    pub const DATA: usize = 1;
    pub const NOTIFIER_CREATED: usize = 2;
    pub const NOTIFIER_DROPPED: usize = 3;
    /// Emitted by iceoryx2's dead-node cleanup when a publishing process died.
    pub const NOTIFIER_DEAD: usize = 4;
}

/// Quality of service shared by every participant of a topic (identical on create and
/// open, so the first process to start decides nothing by accident).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late joiner can get (the latest one).
    pub history: usize,
    /// Per-subscriber queue; with safe overflow the oldest unread sample is replaced.
    pub buffer: usize,
    /// Includes room for a crashed instance whose slot is not yet reclaimed, and for test
    /// rogues.
    pub max_publishers: usize,
    /// Includes room for tools (`safenav echo`, `latency`, the recorder).
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

pub const DEFAULT_QOS: Qos = Qos { history: 1, buffer: 4, max_publishers: 4, max_subscribers: 16, max_nodes: 32 };

/// A payload type bound to its topic.
pub trait Message: ZeroCopySend + Copy + Default + core::fmt::Debug + Validate + 'static {
    /// iceoryx2 service name.
    const TOPIC: &'static str;
    /// Short name for command lines and reports (`safenav echo imu`).
    const SHORT: &'static str;
    const QOS: Qos = DEFAULT_QOS;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! bind_topics {
    ($($t:ty => $topic:literal, $short:literal $(, $qos:expr)?;)+) => {
        $(impl Message for $t {
            const TOPIC: &'static str = $topic;
            const SHORT: &'static str = $short;
            $(const QOS: Qos = $qos;)?
            fn header(&self) -> &Header { &self.header }
            fn header_mut(&mut self) -> &mut Header { &mut self.header }
        })+

        /// Every topic, for tools that list or record them.
        pub const ALL: &[TopicInfo] = &[$(TopicInfo {
            name: $topic,
            short: $short,
            type_name: stringify!($t),
            size: core::mem::size_of::<$t>(),
        }),+];
    };
}

/// Static description of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicInfo {
    pub name: &'static str,
    pub short: &'static str,
    pub type_name: &'static str,
    pub size: usize,
}

bind_topics! {
    ImuSample => "safenav/sensors/imu", "imu";
    LidarScan => "safenav/sensors/lidar", "lidar";
    RadarDetections => "safenav/sensors/radar", "radar";
    StateEstimate => "safenav/estimate/state", "state";
    ControlCommand => "safenav/control/command", "command";
    SafetyState => "safenav/safety/state", "safety";
    // The simulator's motor model takes every one in order: a late physics step must see
    // the zero between two commands (16 = 320 ms of the base's 20 ms output).
    AppliedMotion => "safenav/base/applied", "applied",
        Qos { buffer: 16, ..DEFAULT_QOS };
    Health => "safenav/health", "health",
        Qos { max_publishers: 24, ..DEFAULT_QOS };
    GroundTruth => "safenav/sim/truth", "truth";
}

/// Looks a topic up by its short name or full service name.
pub fn find(name: &str) -> Option<&'static TopicInfo> {
    ALL.iter().find(|t| t.short == name || t.name == name)
}

/// Evaluates `$body` with the type alias `$M` bound to the payload type of the topic whose
/// short name is `$short`: `Some(result)`, or `None` for an unknown name. This is how tools
/// pick a type from a name given at run time.
///
/// ```
/// let size = ipc_types::with_topic!("imu", M => core::mem::size_of::<M>());
/// assert_eq!(size, Some(core::mem::size_of::<ipc_types::ImuSample>()));
/// ```
#[macro_export]
macro_rules! with_topic {
    ($short:expr, $M:ident => $body:expr) => {
        match $short {
            "imu" => {
                type $M = $crate::ImuSample;
                Some($body)
            }
            "lidar" => {
                type $M = $crate::LidarScan;
                Some($body)
            }
            "radar" => {
                type $M = $crate::RadarDetections;
                Some($body)
            }
            "state" => {
                type $M = $crate::StateEstimate;
                Some($body)
            }
            "command" => {
                type $M = $crate::ControlCommand;
                Some($body)
            }
            "safety" => {
                type $M = $crate::SafetyState;
                Some($body)
            }
            "applied" => {
                type $M = $crate::AppliedMotion;
                Some($body)
            }
            "health" => {
                type $M = $crate::Health;
                Some($body)
            }
            "truth" => {
                type $M = $crate::GroundTruth;
                Some($body)
            }
            _ => None,
        }
    };
}
