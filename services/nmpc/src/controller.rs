//! The receding-horizon controller: what the service runs every period, without I/O or
//! clocks. Each [`Controller::step`] takes the robot's pose and the tracked obstacles and
//! returns the command to send (the first control of the plan, or a stop) with its status.

use crate::config::NmpcConfig;
use crate::planner::{Plan, Planner};
use crate::problem::{Control, Obstacle, Problem, Solution, SqpStatus, State};
use crate::reference::{Keep, Polyline, follow_line};
use crate::sqp::Sqp;
use ipc_types::SolverStatus;
use std::time::{Duration, Instant};

/// What one control step decided.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    pub status: SolverStatus,
    /// The control to apply now; zero unless the status is Solved or Acceptable.
    pub control: Control,
    /// The deployed objective of the plan (0 when there is none).
    pub cost: f64,
    /// The paper's literal objective of the plan (NaN when there is none).
    pub literal_cost: f64,
    /// SQP iterations (QPs) this step.
    pub iterations: u32,
    /// Wall-clock time of the whole step (plan + solve).
    pub solve_time: Duration,
    /// Least predicted obstacle distance over the horizon (m).
    pub min_clearance: f64,
    /// Why, when the command is a stop.
    pub message: String,
}

/// The controller state kept between steps: the path, the progress along it, the previous
/// solution (warm start), the planner's side choices and the solver workspaces.
#[derive(Debug)]
pub struct Controller {
    cfg: NmpcConfig,
    path: Option<Polyline>,
    progress: f64,
    planner: Planner,
    sqp: Sqp,
    problem: Problem,
    solution: Solution,
    alternative: Solution,
    warm: Vec<Control>,
    warm_valid: bool,
    /// Consecutive steps whose warm start stalled.
    stalls: u32,
    guess: Vec<Control>,
    predicted: Vec<State>,
    /// The turn on the spot under way to look at what only the radar ranges (rad turned
    /// so far, direction), `None` when not looking.
    looking: Option<(f64, f64)>,
}

/// Yaw rate of a turn on the spot to look (rad/s).
pub const LOOK_RATE_RADPS: f64 = 0.4;
/// Most a look turns before the halt is accepted (rad): far enough to bring the whole
/// blanked quadrant into the LiDAR's view from either side.
pub const LOOK_MAX_RAD: f64 = std::f64::consts::PI;

impl Controller {
    pub fn new(cfg: NmpcConfig) -> Self {
        let n = cfg.model.horizon;
        let mut problem = Problem::paper(State::default(), n);
        problem.dt = cfg.model.dt_s;
        problem.bounds = cfg.bounds();
        problem.weights = cfg.weights();
        problem.potential = cfg.potential();
        problem.d_safe = cfg.constraints.d_safe_m;
        problem.robot_radius = cfg.model.robot_radius_m;
        problem.constraint = cfg.constraint_mode();
        problem.escape = cfg.constraints.escape_inside_d_safe;
        Self {
            planner: Planner::new(cfg.planner_settings()),
            sqp: Sqp::new(cfg.sqp_settings()),
            solution: Solution::with_horizon(n),
            alternative: Solution::with_horizon(n),
            problem,
            path: None,
            progress: 0.0,
            warm: Vec::with_capacity(n),
            warm_valid: false,
            stalls: 0,
            guess: Vec::with_capacity(n),
            predicted: Vec::with_capacity(n + 1),
            looking: None,
            cfg,
        }
    }

    pub fn config(&self) -> &NmpcConfig {
        &self.cfg
    }

    /// The predicted poses of the last step (`[0]` = the pose it started from; only that one
    /// when the command was a stop).
    pub fn predicted(&self) -> &[State] {
        &self.predicted
    }

    /// The last step's problem (reference, obstacles) and solution, for inspection.
    pub fn last_problem(&self) -> (&Problem, &Solution) {
        (&self.problem, &self.solution)
    }

    /// The path being followed (set from the first valid pose).
    pub fn path(&self) -> Option<&Polyline> {
        self.path.as_ref()
    }

    /// Forget the path and warm start: the next step starts over from its pose.
    pub fn reset(&mut self) {
        self.path = None;
        self.progress = 0.0;
        self.warm_valid = false;
        self.planner.reset();
    }

    /// [`step`](Self::step), and when it halts while something only the radar has ranged
    /// stands at `unresolved` (a world point; robot-frame bearing decides the side), a turn
    /// on the spot instead: the LiDAR then sees where the radar's arc lies and either clears
    /// it or places what is there, and the plan goes on or halts for a known obstacle. A
    /// turn on the spot keeps the robot's centre, so no distance to any obstacle changes.
    /// At most [`LOOK_MAX_RAD`] per halt; then the halt stands.
    pub fn step_or_look(&mut self, pose: State, obstacles: &[Obstacle], unresolved: Option<[f64; 2]>) -> Command {
        let cmd = self.step(pose, obstacles);
        if cmd.status != SolverStatus::Halted {
            if cmd.status != SolverStatus::NoInput {
                self.looking = None;
            }
            return cmd;
        }
        let Some(target) = unresolved else {
            return cmd;
        };
        let dt = self.cfg.model.dt_s;
        let (turned, dir) = *self.looking.get_or_insert_with(|| {
            // The blanked quadrant is front-left: a point at bearing b in it comes into view
            // after turning left by more than b, or right by more than 90° - b.
            let b = ipc_types::wrap((target[1] - pose.y).atan2(target[0] - pose.x) - pose.theta);
            (0.0, if b < std::f64::consts::FRAC_PI_4 { 1.0 } else { -1.0 })
        });
        if turned >= LOOK_MAX_RAD {
            return cmd;
        }
        let omega = dir * LOOK_RATE_RADPS.min(self.cfg.constraints.omega_max_radps);
        self.looking = Some((turned + omega.abs() * dt, dir));
        self.warm_valid = false;
        self.predicted.clear();
        for k in 0..=self.cfg.model.horizon {
            self.predicted.push(State::new(pose.x, pose.y, pose.theta + omega * dt * k as f64));
        }
        Command {
            status: SolverStatus::Solved,
            control: Control { v: 0.0, omega },
            cost: 0.0,
            literal_cost: f64::NAN,
            iterations: 0,
            solve_time: cmd.solve_time,
            min_clearance: f64::NAN,
            message: format!("looking: {}", cmd.message),
        }
    }

    /// A stop because the inputs are unusable.
    pub fn no_input(&mut self, pose: Option<State>, why: impl Into<String>) -> Command {
        self.warm_valid = false;
        self.predicted.clear();
        if let Some(p) = pose.filter(State::is_finite) {
            self.predicted.push(p);
        }
        stop(SolverStatus::NoInput, Duration::ZERO, why.into())
    }

    /// One control step from `pose` with `obstacles` (positions now, constant velocity).
    pub fn step(&mut self, pose: State, obstacles: &[Obstacle]) -> Command {
        let start = Instant::now();
        if !pose.is_finite() {
            return self.no_input(None, "the pose is not finite");
        }
        if let Some(i) = obstacles.iter().position(|o| !o.is_valid()) {
            return self.no_input(Some(pose), format!("obstacle {i} is not finite"));
        }
        self.predicted.clear();
        self.predicted.push(pose);
        let goal = self.cfg.goal();
        if (pose.x - goal.x).hypot(pose.y - goal.y) <= self.cfg.reference.goal_tolerance_m {
            self.warm_valid = false;
            return stop(SolverStatus::GoalReached, start.elapsed(), String::new());
        }
        if self.path.is_none() {
            let mut pts = vec![pose.position()];
            pts.extend_from_slice(&self.cfg.reference.waypoints);
            pts.push(goal.position());
            match Polyline::new(&pts) {
                Ok(p) => self.path = Some(p),
                Err(e) => return self.no_input(Some(pose), format!("path: {e}")),
            }
            self.progress = 0.0;
        }
        let Some(path) = self.path.as_ref() else {
            return self.no_input(Some(pose), "no path");
        };
        self.progress = path.project(pose.position(), self.progress - 0.5, self.progress + 0.5);

        let clearance = self.cfg.constraints.d_safe_m + self.cfg.model.robot_radius_m;
        let bounds = self.cfg.bounds().including(pose.x, pose.y);
        let plan = self.planner.plan(path, self.progress, pose.position(), obstacles, clearance, &bounds);
        let changed = match plan {
            Plan::Blocked { s, goal_occupied } => {
                self.warm_valid = false;
                let why = if goal_occupied {
                    "the goal is within d_safe of an obstacle".to_string()
                } else {
                    format!("no passable side around the obstacles at {s:.2} m along the path")
                };
                return stop(SolverStatus::Halted, start.elapsed(), why);
            }
            Plan::Ready { changed, .. } => changed,
        };

        // The follower keeps out of the potential's band (where the NMPC meets resistance),
        // or off the planned margin without a potential.
        let keep = match self.cfg.potential() {
            crate::problem::Potential::Cutoff { distance_m } => distance_m + self.cfg.model.robot_radius_m,
            _ => clearance + self.cfg.planner.margin_m,
        };
        let p = &mut self.problem;
        p.x0 = pose;
        // The robot may not go further out, but it need not be back in within one step.
        p.bounds = bounds;
        let r = &self.cfg.reference;
        follow_line(
            self.planner.detour(),
            pose,
            r.speed_mps,
            r.lookahead_m,
            0.5 * r.goal_tolerance_m,
            p.dt,
            self.cfg.model.horizon,
            &bounds,
            Some(Keep { obstacles, distance: keep }),
            &mut p.x_ref,
            &mut p.u_ref,
        );
        p.obstacles.clear();
        p.obstacles.extend_from_slice(obstacles);

        // Candidates: the previous plan shifted (warm start, one real-time iteration) and,
        // when there is none or it is unusable, a start from the reference controls. A plan
        // that stalls (stands still where the reference moves) is where the Gauss–Newton
        // model is blind (at v = 0 the heading does not move the robot to first order): one
        // real-time iteration per step would creep there, so a stall gets the rest of the
        // step's QP budget, alternately to converge the warm start and to try the start from
        // the reference; the lower deployed objective wins.
        let deadline = crate::sqp::after(start, self.sqp.settings().time_limit);
        let real_time = self.sqp.settings().real_time;
        let budget = self.sqp.settings().max_iterations;
        let use_warm = self.warm_valid && !changed;
        let mut iterations = 0;
        if use_warm {
            shift(&self.warm, &mut self.guess);
            self.sqp.solve_until(p, Some(&self.guess), &mut self.solution, deadline);
            iterations += self.solution.iterations;
        }
        let stall = use_warm && self.solution.status.is_usable() && stalls(&self.solution, p, &self.cfg, pose, goal);
        self.stalls = if stall { self.stalls + 1 } else { 0 };
        // A stall gets what is left of the iteration budget, on alternate steps for
        // converging the warm start and for the fresh start, so that a step costs at most
        // `max_iterations` QPs.
        let left = budget.saturating_sub(iterations).max(1);
        if stall && self.stalls % 2 == 1 && Instant::now() < deadline {
            self.guess.clear();
            self.guess.extend_from_slice(&self.solution.u);
            self.sqp.settings_mut().real_time = false;
            self.sqp.settings_mut().max_iterations = left;
            self.sqp.solve_until(p, Some(&self.guess), &mut self.alternative, deadline);
            iterations += self.alternative.iterations;
            if self.alternative.status.is_usable() {
                std::mem::swap(&mut self.solution, &mut self.alternative);
            }
        } else if (!use_warm || !self.solution.status.is_usable() || stall) && Instant::now() < deadline {
            self.guess.clear();
            self.guess.extend_from_slice(&p.u_ref);
            self.sqp.settings_mut().real_time = real_time && !stall;
            self.sqp.settings_mut().max_iterations = if stall { left } else { budget };
            self.sqp.solve_until(p, Some(&self.guess), &mut self.alternative, deadline);
            iterations += self.alternative.iterations;
            let (a, b) = (&self.solution, &self.alternative);
            let take = !use_warm
                || (b.status.is_usable() && (!a.status.is_usable() || b.objective < a.objective))
                || (!a.status.is_usable() && b.status == SqpStatus::Infeasible);
            if take {
                std::mem::swap(&mut self.solution, &mut self.alternative);
            }
        }
        self.sqp.settings_mut().real_time = real_time;
        self.sqp.settings_mut().max_iterations = budget;
        self.solution.iterations = iterations;
        let s = &self.solution;
        let elapsed = start.elapsed();
        match s.status {
            SqpStatus::Solved | SqpStatus::Acceptable => {
                self.warm.clear();
                self.warm.extend_from_slice(&s.u);
                self.warm_valid = true;
                self.predicted.clear();
                self.predicted.extend_from_slice(&s.x);
                Command {
                    status: if s.status == SqpStatus::Solved { SolverStatus::Solved } else { SolverStatus::Acceptable },
                    control: s.u[0],
                    cost: s.objective,
                    literal_cost: s.literal_objective,
                    iterations: s.iterations,
                    solve_time: elapsed,
                    min_clearance: s.min_clearance,
                    message: String::new(),
                }
            }
            SqpStatus::Infeasible | SqpStatus::Failed => {
                self.warm_valid = false;
                let status =
                    if s.status == SqpStatus::Infeasible { SolverStatus::Halted } else { SolverStatus::Failed };
                let mut c = stop(status, elapsed, s.message.clone());
                c.iterations = s.iterations;
                c
            }
        }
    }
}

fn stop(status: SolverStatus, solve_time: Duration, message: String) -> Command {
    Command {
        status,
        control: Control::ZERO,
        cost: 0.0,
        literal_cost: f64::NAN,
        iterations: 0,
        solve_time,
        min_clearance: f64::NAN,
        message,
    }
}

/// The plan hardly moves now, or over the horizon, although the reference does.
fn stalls(s: &Solution, p: &Problem, cfg: &NmpcConfig, pose: State, goal: State) -> bool {
    let v_ref = cfg.reference.speed_mps;
    let travel: f64 = s.u.iter().map(|c| c.v.abs() * p.dt).sum();
    let expected = (v_ref * p.dt * p.horizon() as f64).min((pose.x - goal.x).hypot(pose.y - goal.y));
    let now = p.u_ref[0].v > 0.5 * v_ref && s.u[0].v.abs() < 0.25 * p.u_ref[0].v;
    now || travel < 0.5 * expected
}

/// The previous plan one step on: `u_1 … u_{N−1}, u_{N−1}`.
fn shift(prev: &[Control], out: &mut Vec<Control>) {
    out.clear();
    out.extend_from_slice(&prev[1.min(prev.len())..]);
    if let Some(&last) = prev.last() {
        out.push(last);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_input_is_a_stop_with_a_reason() {
        let mut c = Controller::new(NmpcConfig::default());
        let cmd = c.step(State::new(f64::NAN, 0.0, 0.0), &[]);
        assert_eq!((cmd.status, cmd.control), (SolverStatus::NoInput, Control::ZERO));
        assert!(cmd.message.contains("not finite"));
        assert!(c.predicted().is_empty());
        let bad = Obstacle { center: [1.0, 0.0], velocity: [f64::NAN, 0.0], radius: 0.1 };
        let cmd = c.step(State::default(), &[bad]);
        assert_eq!((cmd.status, cmd.control), (SolverStatus::NoInput, Control::ZERO));
        assert!(cmd.message.contains("obstacle 0"));
    }

    #[test]
    fn it_drives_towards_the_goal_and_stops_there() {
        let cfg = NmpcConfig::default();
        let n = cfg.model.horizon;
        let mut c = Controller::new(cfg);
        let cmd = c.step(State::new(1.0, 0.0, 0.0), &[]);
        assert!(matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable), "{cmd:?}");
        assert!(cmd.control.v > 0.1 && cmd.control.omega.abs() < 0.1, "{cmd:?}");
        assert_eq!(c.predicted().len(), n + 1);
        assert!(c.predicted()[n].x > 1.25);
        let cmd = c.step(State::new(3.97, 0.01, 0.0), &[]);
        assert_eq!((cmd.status, cmd.control), (SolverStatus::GoalReached, Control::ZERO));
        assert_eq!(c.predicted().len(), 1);
    }

    #[test]
    fn a_start_a_hair_outside_a_bound_still_drives() {
        // The paper's experiment starts on x = 0, its bound: an estimate 1 mm behind it must
        // not read as "no passable side" (the position bounds are soft in the NMPC).
        // With the walls of the systemd test's arena (y = ±1.5, x = −1) as the EKF sends them,
        // points 0.15 m apart, the old planner halted there: "no passable side around the
        // obstacles at 0.00 m along the path", CI's failure to the letter.
        let mut walls = Vec::new();
        for k in 0..=26 {
            let x = -1.0 + 0.15 * k as f64;
            walls.extend([Obstacle::fixed(x, 1.5, 0.075), Obstacle::fixed(x, -1.5, 0.075)]);
        }
        walls.extend((0..=20).map(|k| Obstacle::fixed(-1.0, -1.5 + 0.15 * k as f64, 0.075)));
        let mut c = Controller::new(NmpcConfig::default());
        let behind = [State::new(-0.001, 0.0, 0.0), State::new(-0.03, 0.0, 0.0)];
        let beside = State::new(0.5, -2.01, 0.0);
        for (obstacles, poses) in [(&[][..], &[behind[0], behind[1], beside][..]), (&walls[..], &behind[..])] {
            for &pose in poses {
                c.reset();
                let cmd = c.step(pose, obstacles);
                let ok = matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable);
                assert!(ok, "{pose:?}, {} obstacles: {cmd:?}", obstacles.len());
                assert!(cmd.control.v > 0.05 || cmd.control.omega.abs() > 0.1, "{pose:?}: {cmd:?}");
            }
        }
    }

    #[test]
    fn a_blocked_corridor_is_a_halt() {
        let mut cfg = NmpcConfig::default();
        cfg.constraints.y_min_m = -0.8;
        cfg.constraints.y_max_m = 0.8;
        let mut c = Controller::new(cfg);
        let wall = [Obstacle::fixed(2.0, 0.45, 0.1), Obstacle::fixed(2.0, -0.45, 0.1)];
        let cmd = c.step(State::default(), &wall);
        assert_eq!((cmd.status, cmd.control), (SolverStatus::Halted, Control::ZERO));
        assert!(cmd.message.contains("no passable side"), "{}", cmd.message);
        let cmd = c.step(State::default(), &wall[1..]);
        assert!(matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable), "{cmd:?}");
    }
}
