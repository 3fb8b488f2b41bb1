//! Range-only obstacles: what the radar ranges that no track and no mapped wall explains.
//!
//! An A121 peak at range ρ says "a surface somewhere on the arc of radius ρ inside the
//! cone". Such an echo is an obstacle from its first frame: a *hypothesis* whose particles
//! are surface points spread over that arc (one per `bearing_step_deg`), fixed in the
//! world. Every later frame tests each particle in the cone against the frame's unexplained
//! ranges: a particle with no range within `gate_m` of its own distance misses, and
//! `misses_to_drop` misses in a row remove it (the object moved, or was never there). A
//! particle that agrees adds its squared residual in units of `sigma_m` to its score
//! (forgetting `forget` a frame); one that scores `chi2_margin` worse than the best of its
//! hypothesis goes, and so does one outside the cone while its hypothesis echoes (one
//! object, one echo, from inside the cone). The robot's own motion (parallax) makes the particles at the wrong
//! bearings disagree with the ranges, so the arc shrinks to where the object is
//! (range-only initialisation as in Blanco et al., IROS 2008: a particle set over the arc,
//! here scored by a likelihood-ratio test instead of resampled).
//! Once a hypothesis's particles lie within `collapse_m` of their centroid, inside the cone
//! and near enough to trust the parallax, it has been localised and becomes a tracked
//! obstacle ([`Collapsed`]); the radar's range updates of the tracker keep it from then on.
//!
//! Particles also go when another sensor explains or clears their place: inside a confirmed
//! track, on a mapped wall, or where a LiDAR ray passed beyond them. Out of every sensor's
//! view they are kept `memory_s` after their hypothesis was last supported (an object does
//! not vanish because the robot turned away). An echo that no particle supports starts a
//! new hypothesis, so a walker whose range changes faster than the gate allows is always
//! represented, as a fresh arc, at their current range.
//!
//! Pure logic: no clock, no I/O; the tracker calls it with the sensor's world pose.

use ipc_types::Pose2D;

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RangeOnlyConfig {
    /// Keep range-only obstacles at all (false: echoes that no track explains are dropped,
    /// the behaviour before this module).
    pub enabled: bool,
    /// Particle spacing across the cone when a hypothesis starts (deg).
    pub bearing_step_deg: f64,
    /// A particle agrees with a range within this (m): 3 σ of the radar's 5 mm plus the
    /// slide of a round object's nearest surface point as the view turns.
    pub gate_m: f64,
    /// Frames in a row without an agreeing range, in the cone, that remove a particle.
    pub misses_to_drop: u32,
    /// σ of one range against a particle (m): the radar's 5 mm, the robot's motion between
    /// frames, the slide of a round object's nearest point.
    pub sigma_m: f64,
    /// A particle whose score exceeds its hypothesis's best by this (χ²) goes.
    pub chi2_margin: f64,
    /// Score kept per frame (0..1): older residuals weigh less, so a slow drift of the
    /// surface point does not condemn the right particle.
    pub forget: f64,
    /// A hypothesis whose particles all lie this close to their centroid (m) is localised.
    pub collapse_m: f64,
    /// ... provided the sensor moved at least this far (m) since it started: without
    /// parallax nothing has been learned.
    pub collapse_baseline_m: f64,
    /// ... and its centroid lies at least this far inside the cone's edges (deg): an
    /// unmapped wall's echo comes from where the cone's edge crosses it, a place that
    /// slides with the robot, so its particles there never localise anything ...
    pub collapse_inside_deg: f64,
    /// ... and within this distance of the sensor (m): farther off, a short baseline
    /// turns the bearing too little to tell.
    pub collapse_range_m: f64,
    /// Kept this long after last supported by a range (s), while out of view.
    pub memory_s: f64,
    /// Published points along an arc at most this far apart (m).
    pub publish_spacing_m: f64,
    /// Pieces are published within this distance of the robot's centre (m): what the NMPC
    /// can reach within its horizon (0.15 m/s × 2 s) plus d_safe and the robot's radius
    /// is 1.0 m; half a metre more for a walker's approach. Farther hypotheses go on shrinking, unpublished: a full arc 2.5 m off
    /// (an unmapped wall at the cone's edge) would close the goal to a robot that has 15 s
    /// to learn where it really is.
    pub publish_range_m: f64,
    /// Most particles held over all hypotheses; the oldest hypotheses go first.
    pub max_particles: usize,
}

impl Default for RangeOnlyConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            bearing_step_deg: 1.0,
            gate_m: 0.04,
            misses_to_drop: 2,
            sigma_m: 0.01,
            chi2_margin: 12.0,
            forget: 0.98,
            collapse_m: 0.06,
            collapse_baseline_m: 0.10,
            collapse_inside_deg: 2.0,
            collapse_range_m: 2.0,
            memory_s: 8.0,
            publish_spacing_m: 0.10,
            publish_range_m: 1.5,
            max_particles: 4000,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Particle {
    p: [f64; 2],
    misses: u32,
    /// Forgetting sum of squared residuals, in σ.
    chi2: f64,
    hypothesis: u32,
}

/// One echo's arc, shrinking.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    pub id: u32,
    pub born_s: f64,
    /// Last frame a range agreed with one of its particles (s).
    pub supported_s: f64,
    /// Where the sensor was when it started (for the parallax baseline).
    origin: [f64; 2],
    /// Farthest the sensor has been from `origin` since (m).
    baseline_m: f64,
}

/// A published piece of a hypothesis: a disc that covers part of its particles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcPiece {
    pub hypothesis: u32,
    pub center: [f64; 2],
    pub radius: f64,
    pub born_s: f64,
    pub supported_s: f64,
}

/// A localised hypothesis: its particles' centroid (a surface point) and their spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collapsed {
    pub surface: [f64; 2],
    pub spread_m: f64,
    /// Where the sensor was when it collapsed: the object lies beyond `surface` from here.
    pub sensor: [f64; 2],
}

/// What explains or clears a place, as the tracker knows it.
pub trait Explains {
    /// Something the tracker already represents is there (a track, a wall point).
    fn occupied(&self, p: [f64; 2]) -> bool;
}

impl<F: Fn([f64; 2]) -> bool> Explains for F {
    fn occupied(&self, p: [f64; 2]) -> bool {
        self(p)
    }
}

#[derive(Debug, Clone, Default)]
pub struct RangeOnly {
    pub cfg: RangeOnlyConfig,
    particles: Vec<Particle>,
    pub hypotheses: Vec<Hypothesis>,
    next_id: u32,
}

/// Distance between two points (m).
pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Whether `p` lies in the cone of `fov` (rad) from `sensor`.
fn in_cone(p: [f64; 2], sensor: &Pose2D, fov: f64) -> bool {
    let b = (p[1] - sensor.y).atan2(p[0] - sensor.x);
    ipc_types::wrap(b - sensor.yaw).abs() <= fov / 2.0 + 1e-9
}

/// The radar frame's geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame<'a> {
    pub sensor: Pose2D,
    pub fov_rad: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// The ranges that neither a track nor a mapped wall explains.
    pub ranges: &'a [f64],
}

impl RangeOnly {
    pub fn new(cfg: RangeOnlyConfig) -> Self {
        Self { cfg, particles: Vec::new(), hypotheses: Vec::new(), next_id: 1 }
    }

    pub fn particle_count(&self) -> usize {
        self.particles.len()
    }

    /// The hypotheses held (each an arc, or what is left of it).
    pub fn hypotheses(&self) -> &[Hypothesis] {
        &self.hypotheses
    }

    /// One radar frame at time `now_s`. Returns the hypotheses that localised in it (their
    /// particles are gone; the caller makes them tracks).
    pub fn update(&mut self, now_s: f64, frame: &Frame<'_>, explains: &impl Explains) -> Vec<Collapsed> {
        if !self.cfg.enabled {
            self.particles.clear();
            self.hypotheses.clear();
            return Vec::new();
        }
        let origin = [frame.sensor.x, frame.sensor.y];
        let observable = |d: f64| d >= frame.range_min_m && d <= frame.range_max_m;
        let mut supported = vec![false; frame.ranges.len()];
        let mut support_of: Vec<u32> = Vec::new();
        let (forget, sigma2) = (self.cfg.forget.clamp(0.0, 1.0), self.cfg.sigma_m.max(1e-4).powi(2));
        let visible: Vec<bool> = self
            .particles
            .iter()
            .map(|q| observable(dist(q.p, origin)) && in_cone(q.p, &frame.sensor, frame.fov_rad))
            .collect();
        for (q, _) in self.particles.iter_mut().zip(&visible).filter(|(_, v)| **v) {
            let d = dist(q.p, origin);
            let best =
                frame.ranges.iter().enumerate().map(|(i, &r)| (i, (r - d).abs())).min_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((i, e)) if e <= self.cfg.gate_m => {
                    q.misses = 0;
                    q.chi2 = forget * q.chi2 + e * e / sigma2;
                    supported[i] = true;
                    support_of.push(q.hypothesis);
                }
                _ => q.misses += 1,
            }
        }
        support_of.sort_unstable();
        support_of.dedup();
        // A hypothesis is one object, and one that echoed is in the cone: its particles
        // outside the cone (or its range) are not where it is.
        for (q, _) in self.particles.iter_mut().zip(&visible).filter(|(_, v)| !**v) {
            if support_of.binary_search(&q.hypothesis).is_ok() {
                q.misses += 1;
            }
        }
        let drop_after = self.cfg.misses_to_drop.max(1);
        self.particles.retain(|q| q.misses < drop_after && !explains.occupied(q.p));
        self.score_out();
        for h in &mut self.hypotheses {
            if support_of.binary_search(&h.id).is_ok() {
                h.supported_s = now_s;
            }
            h.baseline_m = h.baseline_m.max(dist(h.origin, origin));
        }
        for (i, &rho) in frame.ranges.iter().enumerate() {
            if !supported[i] && observable(rho) {
                self.spawn(now_s, frame, rho, explains);
            }
        }
        self.forget(now_s);
        self.collapse(&frame.sensor, frame.fov_rad)
    }

    /// A new hypothesis over the arc of `rho` across the cone, less the places already
    /// explained.
    fn spawn(&mut self, now_s: f64, frame: &Frame<'_>, rho: f64, explains: &impl Explains) {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        let step = self.cfg.bearing_step_deg.max(0.05).to_radians();
        let n = (frame.fov_rad / step).floor() as usize;
        let first = -0.5 * n as f64 * step;
        let before = self.particles.len();
        for k in 0..=n {
            let a = frame.sensor.yaw + first + k as f64 * step;
            let p = [frame.sensor.x + rho * a.cos(), frame.sensor.y + rho * a.sin()];
            if !explains.occupied(p) {
                self.particles.push(Particle { p, misses: 0, chi2: 0.0, hypothesis: id });
            }
        }
        if self.particles.len() > before {
            let origin = [frame.sensor.x, frame.sensor.y];
            self.hypotheses.push(Hypothesis { id, born_s: now_s, supported_s: now_s, origin, baseline_m: 0.0 });
        }
    }

    /// Removes the particles that score `chi2_margin` worse than the best of their
    /// hypothesis (particles are kept grouped by hypothesis, in spawn order).
    fn score_out(&mut self) {
        let margin = self.cfg.chi2_margin;
        let mut best: Vec<(u32, f64)> = Vec::new();
        for q in &self.particles {
            match best.last_mut() {
                Some((h, b)) if *h == q.hypothesis => *b = b.min(q.chi2),
                _ => best.push((q.hypothesis, q.chi2)),
            }
        }
        let mut k = 0;
        self.particles.retain(|q| {
            while best[k].0 != q.hypothesis {
                k += 1;
            }
            q.chi2 <= best[k].1 + margin
        });
    }

    /// Drops hypotheses without particles, unsupported for `memory_s`, and the oldest past
    /// `max_particles`.
    fn forget(&mut self, now_s: f64) {
        let memory = self.cfg.memory_s;
        self.hypotheses.retain(|h| now_s - h.supported_s <= memory);
        let mut live: Vec<u32> = self.hypotheses.iter().map(|h| h.id).collect();
        live.sort_unstable();
        self.particles.retain(|q| live.binary_search(&q.hypothesis).is_ok());
        while self.particles.len() > self.cfg.max_particles && !self.hypotheses.is_empty() {
            let oldest = self.hypotheses.remove(0).id;
            self.particles.retain(|q| q.hypothesis != oldest);
        }
        self.drop_empty_hypotheses();
    }

    fn collapse(&mut self, pose: &Pose2D, fov: f64) -> Vec<Collapsed> {
        let mut out = Vec::new();
        let sensor = [pose.x, pose.y];
        let (collapse_m, baseline) = (self.cfg.collapse_m, self.cfg.collapse_baseline_m);
        let inside = fov / 2.0 - self.cfg.collapse_inside_deg.to_radians();
        let mut gone = Vec::new();
        for h in &self.hypotheses {
            if h.baseline_m < baseline {
                continue;
            }
            let (c, spread) = self.centroid(h.id);
            let bearing = ipc_types::wrap((c[1] - sensor[1]).atan2(c[0] - sensor[0]) - pose.yaw);
            if spread <= collapse_m && bearing.abs() <= inside && dist(c, sensor) <= self.cfg.collapse_range_m {
                out.push(Collapsed { surface: c, spread_m: spread, sensor });
                gone.push(h.id);
            }
        }
        if !gone.is_empty() {
            self.particles.retain(|q| !gone.contains(&q.hypothesis));
            self.hypotheses.retain(|h| !gone.contains(&h.id));
        }
        out
    }

    /// Centroid of a hypothesis's particles and their largest distance to it.
    fn centroid(&self, id: u32) -> ([f64; 2], f64) {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for q in self.particles.iter().filter(|q| q.hypothesis == id) {
            sx += q.p[0];
            sy += q.p[1];
            n += 1;
        }
        let c = [sx / n.max(1) as f64, sy / n.max(1) as f64];
        let spread = self.particles.iter().filter(|q| q.hypothesis == id).map(|q| dist(q.p, c)).fold(0.0, f64::max);
        (c, spread)
    }

    /// Drops the hypotheses that have no particle left.
    fn drop_empty_hypotheses(&mut self) {
        let mut with: Vec<u32> = self.particles.iter().map(|q| q.hypothesis).collect();
        with.sort_unstable();
        with.dedup();
        self.hypotheses.retain(|h| with.binary_search(&h.id).is_ok());
    }

    /// Removes the particles that `clear` says a sensor has seen free (a LiDAR ray passed
    /// beyond them) or that something else now explains.
    pub fn clear(&mut self, clear: impl Fn([f64; 2]) -> bool) {
        self.particles.retain(|q| !clear(q.p));
        self.drop_empty_hypotheses();
    }

    /// Every hypothesis as discs that together cover all its particles: points about
    /// `publish_spacing_m` apart along the arc, each as wide as the farthest particle it
    /// stands for.
    pub fn pieces(&self, out: &mut Vec<ArcPiece>) {
        let spacing = self.cfg.publish_spacing_m.max(0.01);
        for h in &self.hypotheses {
            let first = out.len();
            // Particles keep their order across the arc, so thinning in order keeps
            // neighbours together.
            let mine: Vec<[f64; 2]> = self.particles.iter().filter(|q| q.hypothesis == h.id).map(|q| q.p).collect();
            let mut last: Option<[f64; 2]> = None;
            for (i, &p) in mine.iter().enumerate() {
                // A piece where the next particle would lie farther than `spacing` from the
                // last piece, so that pieces stand at most `spacing` apart.
                let next_far = mine.get(i + 1).is_none_or(|n| last.is_none_or(|l| dist(l, *n) > spacing));
                if last.is_none() || next_far {
                    out.push(ArcPiece {
                        hypothesis: h.id,
                        center: p,
                        radius: 0.0,
                        born_s: h.born_s,
                        supported_s: h.supported_s,
                    });
                    last = Some(p);
                }
            }
            for q in &mine {
                if let Some(piece) =
                    out[first..].iter_mut().min_by(|a, b| dist(a.center, *q).total_cmp(&dist(b.center, *q)))
                {
                    piece.radius = piece.radius.max(dist(piece.center, *q));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nothing(_: [f64; 2]) -> bool {
        false
    }

    fn frame(sensor: Pose2D, ranges: &[f64]) -> Frame<'_> {
        Frame { sensor, fov_rad: 65f64.to_radians(), range_min_m: 0.1, range_max_m: 3.0, ranges }
    }

    /// The sensor's range to the nearest point of a circle.
    fn range_to(sensor: &Pose2D, c: [f64; 2], r: f64) -> f64 {
        dist([sensor.x, sensor.y], c) - r
    }

    #[test]
    fn an_unexplained_echo_is_an_arc_across_the_cone_at_once() {
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        ro.update(0.0, &frame(s, &[1.2]), &nothing);
        let mut pieces = Vec::new();
        ro.pieces(&mut pieces);
        // 65° of a 1.2 m arc is 1.36 m: about 14 pieces 0.1 m apart, all at 1.2 m.
        assert!((12..=20).contains(&pieces.len()), "{}", pieces.len());
        for p in &pieces {
            assert!((dist(p.center, [0.0, 0.0]) - 1.2).abs() < 1e-9);
            assert!(p.radius <= 0.06, "{p:?}");
        }
        let bearings: Vec<f64> = pieces.iter().map(|p| p.center[1].atan2(p.center[0]).to_degrees()).collect();
        assert!(bearings.iter().any(|b| *b < 14.0) && bearings.iter().any(|b| *b > 76.0), "{bearings:?}");
    }

    #[test]
    fn parallax_localises_a_static_post_and_it_collapses() {
        // A post of 0.1 m radius 1.0 m ahead, 0.5 m to the left; the sensor drives along +x.
        let (c, r) = ([1.0, 0.5], 0.1);
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let mut collapsed = None;
        // The radar's noise: σ 5 mm (sum of 12 uniforms, a deterministic generator).
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut noise = move || {
            let mut sum = 0.0;
            for _ in 0..12 {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                sum += (seed >> 11) as f64 / (1u64 << 53) as f64;
            }
            (sum - 6.0) * 0.00505
        };
        for k in 0..60 {
            let s = Pose2D { x: 0.0075 * k as f64, y: 0.0, yaw: 45f64.to_radians() };
            let rho = range_to(&s, c, r) + noise();
            let out = ro.update(k as f64 * 0.05, &frame(s, &[rho]), &nothing);
            if let Some(o) = out.first() {
                collapsed = Some((k, *o));
                break;
            }
        }
        let (k, o) = collapsed.expect("the arc never collapsed");
        // Within 3 s of moving (60 frames at 20 Hz) and near the post's surface.
        assert!(k < 60);
        let surface_error = (dist(o.surface, c) - r).abs();
        assert!(surface_error < 0.05, "surface point {:?} is {surface_error:.3} m off the post", o.surface);
        assert!(ro.hypotheses.is_empty());
    }

    #[test]
    fn a_standing_robot_keeps_the_whole_arc() {
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        for k in 0..100 {
            assert!(ro.update(k as f64 * 0.05, &frame(s, &[0.8]), &nothing).is_empty());
        }
        let mut pieces = Vec::new();
        ro.pieces(&mut pieces);
        assert!(pieces.len() >= 8, "{}", pieces.len());
    }

    #[test]
    fn a_walker_is_always_represented_at_their_range() {
        // Coming straight at the sensor at 1 m/s: 5 cm a frame, beyond the gate.
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        for k in 0..30 {
            let rho = 2.5 - 0.05 * k as f64;
            ro.update(k as f64 * 0.05, &frame(s, &[rho]), &nothing);
            let mut pieces = Vec::new();
            ro.pieces(&mut pieces);
            let nearest = pieces.iter().map(|p| dist(p.center, [0.0, 0.0]) - p.radius).fold(f64::INFINITY, f64::min);
            assert!(nearest <= rho + 1e-9 && nearest > rho - 0.07, "frame {k}: nearest {nearest:.3}, range {rho:.3}");
        }
        // The old arcs went: at most two frames' worth of particles.
        assert!(ro.particle_count() <= 3 * 66, "{}", ro.particle_count());
    }

    #[test]
    fn what_a_track_explains_or_a_ray_clears_is_not_kept() {
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        // A track stands on the left half of the arc.
        let left = |p: [f64; 2]| p[1].atan2(p[0]) > 45f64.to_radians();
        ro.update(0.0, &frame(s, &[1.0]), &left);
        let mut pieces = Vec::new();
        ro.pieces(&mut pieces);
        assert!(pieces.iter().all(|p| p.center[1].atan2(p.center[0]) <= 45.5f64.to_radians()));
        ro.clear(|_| true);
        assert_eq!(ro.particle_count(), 0);
        assert!(ro.hypotheses.is_empty());
    }

    #[test]
    fn out_of_view_a_hypothesis_is_remembered_then_forgotten() {
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        ro.update(0.0, &frame(s, &[1.0]), &nothing);
        // The robot turns the cone away: nothing tests the particles.
        let away = Pose2D { yaw: 225f64.to_radians(), ..s };
        ro.update(5.0, &frame(away, &[]), &nothing);
        assert!(ro.particle_count() > 0);
        ro.update(8.5, &frame(away, &[]), &nothing);
        assert_eq!(ro.particle_count(), 0);
    }

    #[test]
    fn no_echo_in_the_cone_clears_the_arc() {
        let mut ro = RangeOnly::new(RangeOnlyConfig::default());
        let s = Pose2D { x: 0.0, y: 0.0, yaw: 45f64.to_radians() };
        ro.update(0.0, &frame(s, &[1.0]), &nothing);
        ro.update(0.05, &frame(s, &[]), &nothing);
        assert!(ro.particle_count() > 0, "one miss is not yet absence");
        ro.update(0.10, &frame(s, &[]), &nothing);
        assert_eq!(ro.particle_count(), 0);
    }
}
