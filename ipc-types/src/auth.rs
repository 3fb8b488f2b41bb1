//! What the authentication tag of a control message covers.
//!
//! Only the NMPC may command motion and only the watchdog may allow it. Each of the two
//! control topics therefore carries a keyed tag (SipHash-2-4 under a 128-bit key that only
//! the signer and its verifiers hold; `safenav_runtime::auth` computes it) over every field
//! of the message but the tag itself, topic name first. A command's tag is 64 bits
//! (`header.auth_tag` low, `auth_tag_hi` high), a verdict's 32 bits (`header.auth_tag`), as
//! truncated MACs go on real-time buses (AUTOSAR SecOC: 24–64 bits plus a freshness value):
//! the freshness here is the stamp, which a verifier requires to grow, and a verdict alone
//! moves nothing. The fields are fed one by one, never the struct's raw bytes.

use crate::{ControlCommand, Header, Pose2D, SafetyState};
use std::hash::Hasher;

/// A message that is signed on its topic.
pub trait Signed: Copy {
    /// What the tag is computed under, so that a tag of one topic is none of another's.
    const DOMAIN: &'static [u8];
    /// How many bits of the 64-bit keyed hash the message carries.
    const TAG_BITS: u32;
    /// Every field except the tag, in a fixed order.
    fn feed(&self, h: &mut impl Hasher);
    /// The tag the message carries.
    fn tag(&self) -> u64;
    fn set_tag(&mut self, tag: u64);
}

fn header(h: &mut impl Hasher, x: &Header) {
    h.write_u64(x.seq);
    h.write_u64(x.stamp_ns);
    h.write_u64(x.source_stamp_ns);
    h.write_u64(x.trigger_stamp_ns);
    h.write_u32(x.producer);
}

fn pose(h: &mut impl Hasher, p: &Pose2D) {
    h.write_u64(p.x.to_bits());
    h.write_u64(p.y.to_bits());
    h.write_u64(p.yaw.to_bits());
}

impl Signed for ControlCommand {
    const DOMAIN: &'static [u8] = b"safenav.ControlCommand";
    const TAG_BITS: u32 = 64;

    fn feed(&self, h: &mut impl Hasher) {
        header(h, &self.header);
        for f in [self.v_mps, self.omega_radps, self.cost] {
            h.write_u64(f.to_bits());
        }
        h.write_u64(self.valid_until_ns);
        for u in [self.solve_time_us, self.iterations, self.status, self.predicted_len, self.halt_reason] {
            h.write_u32(u);
        }
        for p in &self.predicted {
            pose(h, p);
        }
    }

    fn tag(&self) -> u64 {
        u64::from(self.header.auth_tag) | u64::from(self.auth_tag_hi) << 32
    }

    fn set_tag(&mut self, tag: u64) {
        self.header.auth_tag = tag as u32;
        self.auth_tag_hi = (tag >> 32) as u32;
    }
}

impl Signed for SafetyState {
    const DOMAIN: &'static [u8] = b"safenav.SafetyState";
    const TAG_BITS: u32 = 32;

    fn feed(&self, h: &mut impl Hasher) {
        header(h, &self.header);
        for u in [self.mode, self.reason, self.stops_total, self.fresh_commands] {
            h.write_u32(u);
        }
        h.write_u64(self.since_ns);
        for a in self.input_age_ns {
            h.write_u64(a);
        }
    }

    fn tag(&self) -> u64 {
        u64::from(self.header.auth_tag)
    }

    fn set_tag(&mut self, tag: u64) {
        self.header.auth_tag = tag as u32;
    }
}

/// The part of a 64-bit keyed hash that `M` carries.
pub fn truncate<M: Signed>(hash: u64) -> u64 {
    if M::TAG_BITS >= 64 { hash } else { hash & ((1u64 << M::TAG_BITS) - 1) }
}
