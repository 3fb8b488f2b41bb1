//! What the route planner remembers: static obstacles seen earlier and no longer in the
//! estimate.
//!
//! The estimate holds what the sensors support now: a post hidden behind a nearer one, or
//! left behind as the robot turns away, is dropped by the tracker after `coast_s`. Searched
//! on that alone, a route that a minute ago ended in a dead end looks open again as soon as
//! the robot has turned round, and the robot drives back into it: in seeded post fields it
//! went to and fro between the same two dead ends until its time was up. So the controller
//! keeps every static obstacle it was given (tracks and wall points, never the radar's
//! arcs, which are hypotheses, nor anything moving) for `route.memory_s` after it was last
//! in the estimate, and the route planner searches around these as well.
//!
//! Memory only steers the choice of route. The NMPC's constraints and the reference's
//! bending use the estimate alone, and a route search that finds nothing with the memory is
//! repeated without it: something remembered that has gone (a person who stood, then
//! walked off) can make a route longer, never cause a halt.

use crate::problem::Obstacle;

/// Most obstacles remembered; beyond it the longest unseen go first.
pub const MAX_REMEMBERED: usize = 256;
/// Slower than this (m/s) an obstacle counts as static.
pub const STATIC_MPS: f64 = 0.05;
/// Static for this long (s) an obstacle is settled: a route may pass it at d_safe. The
/// tracker calls a walker static for a second or two now and then (measured: 1.7 s of a
/// head-on walker at 0.3 m/s), and a route squeezed past where it stood was walked into.
pub const SETTLED_S: f64 = 5.0;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    obstacle: Obstacle,
    /// Time (s, the controller's own clock) it was last in the estimate.
    seen_s: f64,
    /// Time it was first seen static, here (no moving sighting since).
    since_s: f64,
}

/// Static obstacles remembered for `memory_s` after last seen.
#[derive(Debug, Clone, Default)]
pub struct Memory {
    memory_s: f64,
    now_s: f64,
    entries: Vec<Entry>,
}

impl Memory {
    pub fn new(memory_s: f64) -> Self {
        Self { memory_s, ..Self::default() }
    }

    /// Forgets everything (a new path or goal keeps what was seen: only a reset clears).
    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// How many obstacles are remembered.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Time moves on by `dt_s`; `seen` are the static obstacles in the estimate now. One
    /// that overlaps a remembered one replaces it (the newer position and size), others are
    /// added; entries unseen for longer than `memory_s` are dropped.
    pub fn update(&mut self, dt_s: f64, seen: impl IntoIterator<Item = Obstacle>) {
        self.now_s += dt_s;
        let now = self.now_s;
        for o in seen {
            if !o.is_valid() {
                continue;
            }
            if o.velocity[0].hypot(o.velocity[1]) >= STATIC_MPS {
                // Something moving where a static one was: that one was it.
                self.entries.retain(|e| !overlaps(&e.obstacle, &o));
                continue;
            }
            match self.entries.iter_mut().find(|e| overlaps(&e.obstacle, &o)) {
                Some(e) => *e = Entry { obstacle: o, seen_s: now, since_s: e.since_s },
                None => self.entries.push(Entry { obstacle: o, seen_s: now, since_s: now }),
            }
        }
        let keep = self.memory_s;
        self.entries.retain(|e| now - e.seen_s <= keep);
        if self.entries.len() > MAX_REMEMBERED {
            self.entries.sort_by(|a, b| b.seen_s.total_cmp(&a.seen_s));
            self.entries.truncate(MAX_REMEMBERED);
        }
    }

    /// `current`, then (with `remembered`) every remembered obstacle that overlaps none of
    /// them, into `out`; each grown by `grow` unless [settled](Self::settled).
    pub fn with_current(&self, current: &[Obstacle], grow: f64, remembered: bool, out: &mut Vec<Obstacle>) {
        let grown = |o: &Obstacle| {
            if self.settled(o) { *o } else { Obstacle { radius: o.radius + grow.max(0.0), ..*o } }
        };
        out.clear();
        out.extend(current.iter().map(grown));
        if remembered {
            out.extend(
                self.entries
                    .iter()
                    .filter(|e| e.seen_s < self.now_s && !current.iter().any(|c| overlaps(&e.obstacle, c)))
                    .map(|e| grown(&e.obstacle)),
            );
        }
    }

    /// Whether `o` is static and has been for [`SETTLED_S`]: it overlaps an entry that long
    /// without a moving sighting.
    pub fn settled(&self, o: &Obstacle) -> bool {
        o.velocity[0].hypot(o.velocity[1]) < STATIC_MPS
            && self.entries.iter().any(|e| self.now_s - e.since_s >= SETTLED_S - 1e-9 && overlaps(&e.obstacle, o))
    }
}

/// Two discs that overlap are one obstacle seen twice.
fn overlaps(a: &Obstacle, b: &Obstacle) -> bool {
    (a.center[0] - b.center[0]).hypot(a.center[1] - b.center[1]) < a.radius + b.radius
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_post_out_of_the_estimate_is_remembered_for_memory_s_then_forgotten() {
        let post = Obstacle::fixed(2.0, 0.5, 0.2);
        let mut m = Memory::new(1.0);
        m.update(0.1, [post]);
        let mut out = Vec::new();
        m.with_current(&[post], 0.0, true, &mut out);
        assert_eq!(out, vec![post], "in the estimate: not twice");
        for _ in 0..10 {
            m.update(0.1, []);
        }
        m.with_current(&[], 0.0, true, &mut out);
        assert_eq!(out, vec![post], "1.0 s unseen: still remembered");
        m.update(0.1, []);
        m.with_current(&[], 0.0, true, &mut out);
        assert!(out.is_empty(), "1.1 s unseen: forgotten");
    }

    #[test]
    fn a_newer_sighting_replaces_the_old_and_moving_things_are_not_kept() {
        let mut m = Memory::new(30.0);
        m.update(0.1, [Obstacle::fixed(2.0, 0.5, 0.2)]);
        m.update(0.1, [Obstacle::fixed(2.05, 0.5, 0.22)]);
        let walker = Obstacle { center: [1.0, -1.0], velocity: [0.3, 0.0], radius: 0.2 };
        m.update(0.1, [walker]);
        m.update(0.1, []);
        let mut out = Vec::new();
        m.with_current(&[], 0.0, true, &mut out);
        assert_eq!(out, vec![Obstacle::fixed(2.05, 0.5, 0.22)]);
    }

    /// Only what stood still for SETTLED_S keeps its size; a walker that paused, or a post
    /// just seen, is grown; a moving sighting where a post was unsettles it.
    #[test]
    fn only_what_stood_still_long_enough_is_settled() {
        let post = Obstacle::fixed(2.0, 0.5, 0.2);
        let mut m = Memory::new(30.0);
        let mut out = Vec::new();
        m.update(0.1, [post]);
        m.with_current(&[post], 0.05, false, &mut out);
        assert_eq!(out[0].radius, 0.25, "just seen: grown");
        for _ in 0..49 {
            m.update(0.1, [post]);
        }
        assert!(!m.settled(&post), "4.9 s static: not yet");
        m.update(0.1, [post]);
        assert!(m.settled(&post), "5 s static: settled");
        m.with_current(&[post], 0.05, false, &mut out);
        assert_eq!(out[0].radius, 0.2);
        let walker = Obstacle { velocity: [0.3, 0.0], ..post };
        assert!(!m.settled(&walker), "moving now: not settled");
        m.update(0.1, [walker]);
        m.update(0.1, [post]);
        assert!(!m.settled(&post), "moved since: not settled");
    }

    #[test]
    fn memory_is_bounded() {
        let mut m = Memory::new(1e6);
        for k in 0..(2 * MAX_REMEMBERED) {
            m.update(0.1, [Obstacle::fixed(k as f64, 0.0, 0.1)]);
        }
        assert_eq!(m.len(), MAX_REMEMBERED);
        let mut out = Vec::new();
        m.update(0.1, []);
        m.with_current(&[], 0.0, true, &mut out);
        // The most recently seen are the ones kept.
        assert!(out.iter().all(|o| o.center[0] >= MAX_REMEMBERED as f64), "{:?}", &out[..3]);
    }
}
