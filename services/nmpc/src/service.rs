//! The process's glue, without I/O: from a `StateEstimate` to the controller's inputs, and
//! from a [`Command`] to the `ControlCommand` message. `main.rs` only moves messages.

use crate::controller::{Command, Controller};
use crate::problem::{Obstacle, State};
use ipc_types::{ControlCommand, MAX_PREDICTED, Pose2D, SensorKind, SolverStatus, StateEstimate, stale};

const MS: u64 = 1_000_000;

/// Health counters, in `Health::counters`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Commands with a plan (Solved / Acceptable).
    pub solves: u64,
    /// Halted: no feasible path.
    pub halts: u64,
    /// Stops for Failed or NoInput.
    pub failures: u64,
    /// Commands published more than the command deadline after the previous one.
    pub overruns: u64,
}

impl Counters {
    pub fn as_array(&self) -> [u64; 4] {
        [self.solves, self.halts, self.failures, self.overruns]
    }

    pub fn count(&mut self, status: SolverStatus) {
        match status {
            SolverStatus::Solved | SolverStatus::Acceptable => self.solves += 1,
            SolverStatus::Halted => self.halts += 1,
            SolverStatus::Failed | SolverStatus::NoInput => self.failures += 1,
            SolverStatus::GoalReached => {}
        }
    }
}

/// How much every obstacle is grown for the uncertainty of the robot's position: `sigmas`
/// σ along the largest axis of the estimate's position covariance, at most `max_m`.
pub fn position_margin(est: &StateEstimate, sigmas: f64, max_m: f64) -> Result<f64, String> {
    let c = &est.covariance;
    let (a, b, d) = (c[0], 0.5 * (c[1] + c[5]), c[6]);
    let largest = 0.5 * (a + d) + (0.25 * (a - d) * (a - d) + b * b).sqrt();
    if !(largest.is_finite() && a >= 0.0 && d >= 0.0) {
        return Err(format!("the estimated position covariance is not a covariance ({a}, {b}, {d})"));
    }
    Ok((sigmas * largest.max(0.0).sqrt()).min(max_m))
}

/// The robot's pose and the obstacles (predicted from the estimate's time to `now_ns` with
/// their velocities, grown by `margin_m`) from an estimate, or why it cannot be used.
pub fn inputs(
    est: &StateEstimate,
    now_ns: u64,
    max_age_ms: u64,
    margin: (f64, f64),
    obstacles: &mut Vec<Obstacle>,
) -> Result<State, String> {
    obstacles.clear();
    let age = now_ns.saturating_sub(est.header.stamp_ns);
    if age > max_age_ms * MS {
        return Err(format!("the estimate is {:.0} ms old (limit {max_age_ms} ms)", age as f64 / 1e6));
    }
    if est.stale & stale::ESTIMATE != 0 {
        return Err("the estimate is flagged stale".into());
    }
    let pose = State::new(est.pose.x, est.pose.y, est.pose.yaw);
    if !pose.is_finite() {
        return Err("the estimated pose is not finite".into());
    }
    let grow = position_margin(est, margin.0, margin.1)?;
    let dt = age as f64 / 1e9;
    for t in est.tracks() {
        let o = Obstacle {
            center: [t.position[0] + t.velocity[0] * dt, t.position[1] + t.velocity[1] * dt],
            velocity: t.velocity,
            radius: t.radius_m + grow,
        };
        if !o.is_valid() {
            return Err(format!("track {} is not finite", t.id));
        }
        obstacles.push(o);
    }
    Ok(pose)
}

/// The nearest piece of a radar arc in the estimate (a range no other sensor has placed):
/// what a halted robot turns to look at.
pub fn unresolved(est: &StateEstimate) -> Option<[f64; 2]> {
    est.tracks()
        .iter()
        .filter(|t| t.last_sensor == SensorKind::RadarArc.code())
        .min_by(|a, b| a.range_m.total_cmp(&b.range_m))
        .map(|t| t.position)
}

/// One control period: the command for the latest estimate (`None`: none received yet).
pub fn control_step(
    ctl: &mut Controller,
    est: Option<&StateEstimate>,
    now_ns: u64,
    obstacles: &mut Vec<Obstacle>,
) -> Command {
    let max_age = ctl.config().control_loop.estimate_max_age_ms;
    let k = &ctl.config().constraints;
    let margin = (k.position_sigmas, k.position_margin_max_m);
    let Some(est) = est else {
        return ctl.no_input(None, "no state estimate yet");
    };
    match inputs(est, now_ns, max_age, margin, obstacles) {
        Ok(pose) => ctl.step_or_look(pose, obstacles, unresolved(est)),
        Err(why) => {
            let pose = State::new(est.pose.x, est.pose.y, est.pose.yaw);
            ctl.no_input(Some(pose), why)
        }
    }
}

/// Logs the changes of what the robot does (moving, at the goal, which kind of stop), not
/// every Solved ↔ Acceptable flip: a stop with where the robot believed it was and how many
/// obstacles it avoided, so that a halt is explainable from the log alone. The same lines
/// in a live run's journal and a fast run's `logs/nmpc.log`.
#[derive(Debug, Default)]
pub struct StatusLog {
    last: Option<SolverStatus>,
}

impl StatusLog {
    pub fn step(&mut self, cmd: &Command, predicted: &[State], obstacles: usize) {
        let class = |s: SolverStatus| if s == SolverStatus::Acceptable { SolverStatus::Solved } else { s };
        if self.last.map(class) != Some(class(cmd.status)) {
            match cmd.status {
                SolverStatus::Solved | SolverStatus::Acceptable => tracing::info!(status = %cmd.status, "moving"),
                SolverStatus::GoalReached => tracing::info!("goal reached"),
                _ => {
                    let at = predicted.first().map(|p| format!("({:.3}, {:.3}, {:.3})", p.x, p.y, p.theta));
                    let at = at.unwrap_or_else(|| "unknown".into());
                    tracing::warn!(status = %cmd.status, obstacles, "stop at {at}: {}", cmd.message)
                }
            }
        }
        self.last = Some(cmd.status);
    }
}

/// Writes `cmd` into the message (not the header's seq / stamp / producer, which the
/// publisher sets): the stamps of the estimate it answers, the command, its status, cost,
/// timing and the predicted poses (at most [`MAX_PREDICTED`]), and `valid_until_ns`.
pub fn fill_command(
    msg: &mut ControlCommand,
    cmd: &Command,
    predicted: &[State],
    est: Option<&StateEstimate>,
    valid_until_ns: u64,
) {
    if let Some(e) = est {
        msg.header.source_stamp_ns = e.header.source_stamp_ns;
        msg.header.trigger_stamp_ns = e.header.stamp_ns;
    }
    let moving = matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable);
    let finite = cmd.control.is_finite();
    msg.v_mps = if moving && finite { cmd.control.v } else { 0.0 };
    msg.omega_radps = if moving && finite { cmd.control.omega } else { 0.0 };
    msg.status = if moving && !finite { SolverStatus::Failed.code() } else { cmd.status.code() };
    msg.cost = if cmd.cost.is_finite() { cmd.cost } else { 0.0 };
    msg.solve_time_us = cmd.solve_time.as_micros().min(u32::MAX as u128) as u32;
    msg.iterations = cmd.iterations;
    msg.halt_reason = match cmd.halt_reason {
        Some(r) if cmd.status == SolverStatus::Halted => r.code(),
        _ => 0,
    };
    let n = predicted.len().min(MAX_PREDICTED);
    for (slot, s) in msg.predicted.iter_mut().zip(&predicted[..n]) {
        *slot = Pose2D { x: s.x, y: s.y, yaw: s.theta };
    }
    msg.predicted_len = n as u32;
    msg.valid_until_ns = valid_until_ns;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NmpcConfig;
    use ipc_types::{ObstacleTrack, Validate};

    fn estimate(stamp: u64) -> StateEstimate {
        let mut e = StateEstimate::default();
        e.header.stamp_ns = stamp;
        e.header.source_stamp_ns = stamp - 5 * MS;
        e.header.seq = 1;
        e.header.producer = ipc_types::Producer::Ekf.code();
        e.orientation_wxyz = [1.0, 0.0, 0.0, 0.0];
        e.min_range_m = f64::INFINITY;
        e
    }

    #[test]
    fn stale_old_or_broken_estimates_are_no_input_and_a_stop() {
        let mut ctl = Controller::new(NmpcConfig::untimed());
        let mut obs = Vec::new();
        let now = 10_000 * MS;
        let c = control_step(&mut ctl, None, now, &mut obs);
        assert_eq!((c.status, c.control.v, c.control.omega), (SolverStatus::NoInput, 0.0, 0.0));
        let old = estimate(now - 300 * MS);
        let c = control_step(&mut ctl, Some(&old), now, &mut obs);
        assert_eq!(c.status, SolverStatus::NoInput);
        assert!(c.message.contains("old"), "{}", c.message);
        let mut flagged = estimate(now - 10 * MS);
        flagged.stale = stale::ESTIMATE;
        assert_eq!(control_step(&mut ctl, Some(&flagged), now, &mut obs).status, SolverStatus::NoInput);
        let mut nan = estimate(now - 10 * MS);
        nan.pose.x = f64::NAN;
        let c = control_step(&mut ctl, Some(&nan), now, &mut obs);
        assert_eq!((c.status, c.control.v), (SolverStatus::NoInput, 0.0));
        assert!(c.message.contains("not finite"));
        // A sensor flag alone (not ESTIMATE) does not stop the controller.
        let mut lidar = estimate(now - 10 * MS);
        lidar.stale = stale::LIDAR;
        let c = control_step(&mut ctl, Some(&lidar), now, &mut obs);
        assert!(matches!(c.status, SolverStatus::Solved | SolverStatus::Acceptable), "{c:?}");
    }

    #[test]
    fn tracks_are_predicted_to_now() {
        let now = 10_000 * MS;
        let mut e = estimate(now - 100 * MS);
        e.track_count = 1;
        e.tracks[0] = ObstacleTrack {
            id: 7,
            position: [2.0, 1.0],
            velocity: [0.5, -1.0],
            radius_m: 0.2,
            ..ObstacleTrack::default()
        };
        let mut obs = Vec::new();
        inputs(&e, now, 250, (0.0, 0.0), &mut obs).unwrap();
        assert_eq!(obs.len(), 1);
        assert!((obs[0].center[0] - 2.05).abs() < 1e-12 && (obs[0].center[1] - 0.9).abs() < 1e-12);
        assert_eq!((obs[0].velocity, obs[0].radius), ([0.5, -1.0], 0.2));
    }

    /// Obstacles grow by 2 σ of the robot's position along its covariance's largest axis,
    /// at most 10 cm; a covariance that is not one is a stop, said why.
    #[test]
    fn obstacles_grow_with_the_uncertainty_of_the_robots_position() {
        let now = 10_000 * MS;
        let mut e = estimate(now - 10 * MS);
        e.track_count = 1;
        e.tracks[0] = ObstacleTrack { position: [2.0, 0.0], radius_m: 0.2, ..ObstacleTrack::default() };
        // σ 1 cm across, 3 mm along: the largest axis counts.
        e.covariance[0] = 0.003f64.powi(2);
        e.covariance[6] = 0.01f64.powi(2);
        let mut obs = Vec::new();
        inputs(&e, now, 250, (2.0, 0.1), &mut obs).unwrap();
        assert!((obs[0].radius - 0.22).abs() < 1e-9, "{}", obs[0].radius);
        e.covariance[6] = 1.0;
        inputs(&e, now, 250, (2.0, 0.1), &mut obs).unwrap();
        assert!((obs[0].radius - 0.3).abs() < 1e-9, "capped: {}", obs[0].radius);
        e.covariance[0] = f64::NAN;
        let mut ctl = Controller::new(NmpcConfig::untimed());
        let c = control_step(&mut ctl, Some(&e), now, &mut obs);
        assert_eq!((c.status, c.control.v), (SolverStatus::NoInput, 0.0));
        assert!(c.message.contains("covariance"), "{}", c.message);
    }

    #[test]
    fn the_message_carries_the_command_and_validates() {
        let now = 10_000 * MS;
        let e = estimate(now - 20 * MS);
        let mut ctl = Controller::new(NmpcConfig::untimed());
        let mut obs = Vec::new();
        let c = control_step(&mut ctl, Some(&e), now, &mut obs);
        assert!(matches!(c.status, SolverStatus::Solved | SolverStatus::Acceptable), "{c:?}");
        let mut msg = ControlCommand::default();
        fill_command(&mut msg, &c, ctl.predicted(), Some(&e), now + 100 * MS);
        msg.header.stamp_ns = now;
        msg.header.seq = 1;
        msg.header.producer = ipc_types::Producer::Nmpc.code();
        msg.validate().unwrap();
        assert_eq!(
            (msg.header.source_stamp_ns, msg.header.trigger_stamp_ns),
            (e.header.source_stamp_ns, e.header.stamp_ns)
        );
        assert_eq!(msg.predicted_len, 21);
        assert!(msg.v_mps > 0.0 && msg.v_mps <= 0.15);
        assert_eq!(msg.status, c.status.code());
        // A stop never carries motion, whatever the command says.
        let mut stop = c.clone();
        stop.status = SolverStatus::Halted;
        fill_command(&mut msg, &stop, &ctl.predicted()[..1], Some(&e), now + 100 * MS);
        assert_eq!((msg.v_mps, msg.omega_radps, msg.predicted_len), (0.0, 0.0, 1));
    }
}
