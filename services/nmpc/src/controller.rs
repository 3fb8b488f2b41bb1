//! The receding-horizon controller: what the service runs every period, without I/O or
//! clocks. Each [`Controller::step`] takes the robot's pose and the tracked obstacles and
//! returns the command to send (the first control of the plan, or a stop) with its status.

use crate::config::NmpcConfig;
use crate::planner::{Plan, Planner};
use crate::problem::{Control, Obstacle, Problem, Solution, SqpStatus, State};
use crate::reference::{Keep, Polyline, follow_line};
use crate::route::{Route, RouteError, Router};
use crate::sqp::Sqp;
use ipc_types::{HaltReason, SolverStatus};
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
    /// Why, when the status is Halted.
    pub halt_reason: Option<HaltReason>,
}

/// The controller state kept between steps: the path, the progress along it, the previous
/// solution (warm start), the planner's side choices and the solver workspaces.
#[derive(Debug)]
pub struct Controller {
    cfg: NmpcConfig,
    path: Option<Polyline>,
    progress: f64,
    planner: Planner,
    router: Router,
    /// The route being followed instead of the configured path, when the replanner found no
    /// passable side.
    routed: Option<Routed>,
    /// The configured waypoints (then the goal) not yet passed; the path's vertices at
    /// `waypoint_s` along it.
    waypoints: Vec<[f64; 2]>,
    waypoint_s: Vec<f64>,
    /// The most progress along the path so far, and the steps since it last grew by
    /// [`PROGRESS_M`]: a robot that drives but gets nowhere (the bending chose a side that
    /// does not lead on) asks the route planner.
    best_progress: f64,
    since_progress: u32,
    /// The obstacles the paths are planned around: [`predict`]ed.
    planned: Vec<Obstacle>,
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

/// A route from the route planner, followed as the path.
#[derive(Debug, Clone, Copy)]
struct Routed {
    /// It ends at the free point nearest to an occupied goal.
    substitute: bool,
    /// Steps since it was searched.
    age: u32,
}

/// Progress along the path (m) that counts as getting on ...
const PROGRESS_M: f64 = 0.05;
/// ... and how long without it (s) before the route planner is asked.
const STUCK_S: f64 = 3.0;

/// The first metres of a route that may lie inside the inflated zone (the robot is leaving it).
const ROUTE_ESCAPE_M: f64 = 0.3;

/// A substitute for an occupied goal replaces the one reached only when this much (m) nearer.
const SUBSTITUTE_GAIN_M: f64 = 0.1;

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
            router: Router::new(cfg.route),
            routed: None,
            waypoints: Vec::new(),
            waypoint_s: Vec::new(),
            best_progress: 0.0,
            since_progress: 0,
            planned: Vec::new(),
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
        self.routed = None;
    }

    /// Whether the path followed is a route from the route planner (not the configured one).
    pub fn routed(&self) -> bool {
        self.routed.is_some()
    }

    /// Follow `points` (the robot's position, then the way to the next waypoint or its
    /// substitute), then the waypoints after the next, from the start of that path.
    fn set_path(&mut self, points: &[[f64; 2]], substitute: bool) -> Result<(), String> {
        let mut pts = points.to_vec();
        if substitute {
            // The way ends there: the waypoints after an occupied one are not driven to.
            self.waypoints.truncate(1);
        } else {
            pts.extend_from_slice(self.waypoints.get(1..).unwrap_or(&[]));
        }
        let path = Polyline::new(&pts)?;
        // The waypoints' arc lengths: each at the first vertex equal to it from the previous
        // one's on, the next one (or its substitute) where `points` ends.
        self.waypoint_s.clear();
        let last = path.points().len() - 1;
        let vertex_of = |w: [f64; 2], from: usize| (from..=last).find(|&i| path.points()[i] == w).unwrap_or(last);
        let mut from = vertex_of(*points.last().unwrap_or(&pts[0]), 0);
        self.waypoint_s.push(path.vertex_s(from));
        for w in self.waypoints.iter().skip(1) {
            from = vertex_of(*w, from);
            self.waypoint_s.push(path.vertex_s(from));
        }
        self.path = Some(path);
        self.progress = 0.0;
        self.best_progress = 0.0;
        self.since_progress = 0;
        self.warm_valid = false;
        self.planner.reset();
        Ok(())
    }

    /// d_safe + the robot's radius: what every distance to an obstacle's surface is held to.
    fn clearance(&self) -> f64 {
        self.cfg.constraints.d_safe_m + self.cfg.model.robot_radius_m
    }

    /// The route planner's way to the next waypoint from `pose`: taken when there is none
    /// now (`must`), or when it is `switch_gain` shorter than what is left of the route
    /// followed, or an occupied goal's substitute enough nearer to the goal. `Ok(true)` when
    /// the path changed.
    fn reroute(
        &mut self,
        pose: State,
        obstacles: &[Obstacle],
        need: f64,
        bounds: &crate::problem::Bounds,
        must: bool,
    ) -> Result<bool, RouteError> {
        let Some(&target) = self.waypoints.first() else {
            return Ok(false);
        };
        let clearance = self.clearance();
        let route: Route = self.router.route(pose.position(), target, obstacles, need, clearance, bounds)?;
        if let (false, Some(path)) = (must, self.path.as_ref()) {
            let end = route.points.last().copied().unwrap_or(target);
            let s_next = self.waypoint_s.first().copied().unwrap_or(path.length());
            let old_end = path.at(s_next, [1.0, 0.0]).0;
            let substitute_now = self.routed.is_some_and(|r| r.substitute);
            let better = match (substitute_now, route.substitute) {
                // The goal is free again: go.
                (true, false) => true,
                (true, true) => distance(end, target) < distance(old_end, target) - SUBSTITUTE_GAIN_M,
                (false, true) => false,
                (false, false) => route.length_m < (1.0 - self.cfg.route.switch_gain) * (s_next - self.progress),
            };
            if !better {
                if let Some(r) = self.routed.as_mut() {
                    r.age = 0;
                }
                return Ok(false);
            }
        }
        // Route points are finite: a path from them always exists.
        if self.set_path(&route.points, route.substitute).is_err() {
            return Ok(false);
        }
        self.routed = Some(Routed { substitute: route.substitute, age: 0 });
        Ok(true)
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
            halt_reason: None,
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

    /// The replanner along the path followed, from the robot's progress (updated).
    fn plan_now(
        &mut self,
        pose: State,
        obstacles: &[Obstacle],
        clearance: f64,
        bounds: &crate::problem::Bounds,
    ) -> Plan {
        let Some(path) = self.path.as_ref() else {
            return Plan::Blocked { s: 0.0, goal_occupied: false };
        };
        self.progress = path.project(pose.position(), self.progress - 0.5, self.progress + 0.5);
        // Waypoints passed (the last, the goal, stays).
        while self.waypoints.len() > 1 && self.waypoint_s.first().is_some_and(|&s| self.progress >= s - 0.05) {
            self.waypoints.remove(0);
            self.waypoint_s.remove(0);
        }
        self.planner.plan(path, self.progress, pose.position(), obstacles, clearance, bounds)
    }

    /// One control step from `pose` with `obstacles` (positions now, constant velocity).
    /// The paths are planned around where moving obstacles will be ([`predict`]); the NMPC
    /// keeps d_safe from the obstacles as they move.
    pub fn step(&mut self, pose: State, obstacles: &[Obstacle]) -> Command {
        let mut planned = std::mem::take(&mut self.planned);
        predict(obstacles, pose.position(), self.cfg.constraints.v_max_mps, &mut planned);
        let cmd = self.step_planned(pose, obstacles, &planned);
        self.planned = planned;
        cmd
    }

    fn step_planned(&mut self, pose: State, obstacles: &[Obstacle], planned: &[Obstacle]) -> Command {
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
            self.waypoints.clear();
            self.waypoints.extend_from_slice(&self.cfg.reference.waypoints);
            self.waypoints.push(goal.position());
            let first = [pose.position(), self.waypoints[0]];
            if let Err(e) = self.set_path(&first, false) {
                return self.no_input(Some(pose), format!("path: {e}"));
            }
            self.routed = None;
        }
        let clearance = self.clearance();
        let need = clearance + self.cfg.planner.margin_m;
        let bounds = self.cfg.bounds().including(pose.x, pose.y);
        let period = (self.cfg.route.replan_period_s / self.cfg.model.dt_s).round().max(1.0) as u32;

        // Stopped at an occupied goal's substitute: searched again now and then, for the goal
        // or a nearer substitute.
        let at_substitute = self.routed.is_some_and(|r| r.substitute)
            && self
                .path
                .as_ref()
                .is_some_and(|p| distance(pose.position(), p.end()) <= self.cfg.reference.goal_tolerance_m);
        if at_substitute {
            let due = self.routed.as_mut().is_some_and(|r| {
                r.age += 1;
                r.age >= period
            });
            if !(due && matches!(self.reroute(pose, planned, need, &bounds, false), Ok(true))) {
                self.warm_valid = false;
                let d = distance(pose.position(), goal.position());
                return halt(
                    HaltReason::GoalOccupied,
                    start.elapsed(),
                    format!(
                        "{}: the goal is within d_safe of an obstacle; stopped at the nearest point reachable, {d:.2} m from it",
                        HaltReason::GoalOccupied.label()
                    ),
                );
            }
        }

        let mut plan = self.plan_now(pose, planned, clearance, &bounds);
        if self.progress > self.best_progress + PROGRESS_M {
            self.best_progress = self.progress;
            self.since_progress = 0;
        } else {
            self.since_progress += 1;
        }
        let stuck = self.since_progress as f64 * self.cfg.model.dt_s >= STUCK_S;
        if stuck {
            self.since_progress = 0;
        }
        let mut rerouted = false;
        if matches!(plan, Plan::Blocked { .. }) || stuck {
            if let Ok(true) = self.reroute(pose, planned, need, &bounds, true) {
                plan = self.plan_now(pose, planned, clearance, &bounds);
                rerouted = true;
            }
        } else if self.routed.is_some_and(|r| r.age + 1 >= period) {
            if let Ok(true) = self.reroute(pose, planned, need, &bounds, false) {
                plan = self.plan_now(pose, planned, clearance, &bounds);
                rerouted = true;
            }
        } else if let Some(r) = self.routed.as_mut() {
            r.age += 1;
        }
        // Along a route that still keeps d_safe, the route itself is the reference when the
        // bending finds no passable side on it.
        if let (Plan::Blocked { goal_occupied: false, .. }, true) = (plan, self.routed.is_some())
            && let Some(path) = self.path.as_ref()
            && Router::clear(path.points(), planned, need - 0.005, self.progress + ROUTE_ESCAPE_M)
        {
            self.planner.follow(path, self.progress, pose.position());
            plan = Plan::Ready { groups: 0, changed: rerouted, cost: 0.0 };
        }
        // No way on, but something moving comes at the robot where it stands: the NMPC holds
        // the robot's place as well as it can, moving out of the way (or backing away)
        // instead of waiting to be walked into.
        if matches!(plan, Plan::Blocked { .. })
            && standing_violation(pose, obstacles, clearance, self.cfg.model.dt_s, self.cfg.model.horizon) > 0.0
            && obstacles.iter().any(|o| o.velocity[0].hypot(o.velocity[1]) >= MOVING_MPS)
        {
            let here = Polyline::new(&[pose.position()]).unwrap_or_default();
            self.planner.follow(&here, 0.0, pose.position());
            plan = Plan::Ready { groups: 0, changed: true, cost: 0.0 };
        }
        let changed = match plan {
            Plan::Blocked { s, goal_occupied } => {
                self.warm_valid = false;
                let (reason, why) = if goal_occupied {
                    (
                        HaltReason::GoalOccupied,
                        "the goal is within d_safe of an obstacle, and no free point nearer to it is reachable"
                            .to_string(),
                    )
                } else {
                    (
                        HaltReason::NoRoute,
                        format!(
                            "no passable side around the obstacles at {s:.2} m along the path, and no way round them in the workspace"
                        ),
                    )
                };
                return halt(reason, start.elapsed(), format!("{}: {why}", reason.label()));
            }
            Plan::Ready { changed, .. } => changed || rerouted,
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
        // A plan to drive: solved, acceptable, or infeasible but the better of two evils
        // when something that moves corners the robot (standing still would let it come
        // further inside d_safe than this plan, the least violation the SQP found).
        let drive = match s.status {
            SqpStatus::Solved => Some((SolverStatus::Solved, String::new())),
            SqpStatus::Acceptable => Some((SolverStatus::Acceptable, String::new())),
            SqpStatus::Infeasible => evasion(p, pose, obstacles, s).map(|still| {
                let message = format!(
                    "evading: standing still, a moving obstacle would come {still:.2} m inside d_safe; this plan {:.2} m",
                    s.max_violation
                );
                (SolverStatus::Acceptable, message)
            }),
            SqpStatus::Failed => None,
        };
        match drive {
            Some((status, message)) => {
                self.warm.clear();
                self.warm.extend_from_slice(&s.u);
                self.warm_valid = true;
                self.predicted.clear();
                self.predicted.extend_from_slice(&s.x);
                Command {
                    status,
                    control: s.u[0],
                    cost: s.objective,
                    literal_cost: s.literal_objective,
                    iterations: s.iterations,
                    solve_time: elapsed,
                    min_clearance: s.min_clearance,
                    message,
                    halt_reason: None,
                }
            }
            None => {
                self.warm_valid = false;
                let mut c = if s.status == SqpStatus::Infeasible {
                    // A route exists, but no motion within the limits keeps d_safe now.
                    halt(HaltReason::Cornered, elapsed, format!("{}: {}", HaltReason::Cornered.label(), s.message))
                } else {
                    stop(SolverStatus::Failed, elapsed, s.message.clone())
                };
                c.iterations = s.iterations;
                c
            }
        }
    }
}

/// How far ahead (s) paths are planned around moving obstacles.
pub const PREDICT_S: f64 = 5.0;
/// Slower than this (m/s), an obstacle is planned around where it is.
const MOVING_MPS: f64 = 0.05;

/// The obstacles to plan around: each where it is now and, when it moves, where it will be
/// over the next [`PREDICT_S`] (constant velocity, discs a radius apart) at the instants
/// the robot could be there too (within `v_max · t` of the robot, plus 0.6 m): a person
/// walking at the robot occupies the place where they would meet, so the path bends round
/// it early instead of when they are a metre away; one crossing ahead closes the way while
/// they cross. Parts the robot cannot reach in time are left out, so a person walking
/// away does not close the way behind them.
pub fn predict(obstacles: &[Obstacle], robot: [f64; 2], v_max: f64, out: &mut Vec<Obstacle>) {
    out.clear();
    for o in obstacles {
        out.push(Obstacle { velocity: [0.0, 0.0], ..*o });
        let speed = o.velocity[0].hypot(o.velocity[1]);
        if !(speed >= MOVING_MPS && speed.is_finite()) {
            continue;
        }
        let dt = o.radius.max(0.05) / speed;
        let mut t = dt;
        while t <= PREDICT_S + 1e-9 {
            let c = o.at_time(t);
            if distance(c, robot) - o.radius <= v_max * t + 0.6 {
                out.push(Obstacle { center: c, velocity: [0.0, 0.0], radius: o.radius });
            }
            t += dt;
        }
    }
}

/// How much less violation (m) a plan must promise than standing still to be driven when
/// d_safe cannot be kept.
const EVADE_GAIN_M: f64 = 0.02;

/// Whether the infeasible plan `s` of `p` is the better of two evils: obstacles that move
/// come at least [`EVADE_GAIN_M`] further inside d_safe over the horizon if the robot stands
/// still than along the plan (which the SQP made the least violation it could). `Some`: how
/// far inside they would come with the robot standing.
fn evasion(p: &Problem, pose: State, obstacles: &[Obstacle], s: &Solution) -> Option<f64> {
    let moving = obstacles.iter().any(|o| o.velocity[0].hypot(o.velocity[1]) >= MOVING_MPS);
    let usable = s.u.first().is_some_and(|u| u.is_finite()) && s.max_violation.is_finite();
    if !(moving && usable) {
        return None;
    }
    let still = standing_violation(pose, obstacles, p.d_safe + p.robot_radius, p.dt, p.horizon());
    (still > s.max_violation + EVADE_GAIN_M).then_some(still)
}

/// The deepest any obstacle comes inside `clearance` of a robot standing at `pose` over
/// `n` steps of `dt` (m, 0 when none does).
fn standing_violation(pose: State, obstacles: &[Obstacle], clearance: f64, dt: f64, n: usize) -> f64 {
    let mut worst: f64 = 0.0;
    for o in obstacles {
        for k in 0..=n {
            let d = distance(pose.position(), o.at_time(dt * k as f64)) - o.radius;
            worst = worst.max(clearance - d);
        }
    }
    worst
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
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
        halt_reason: None,
    }
}

/// A stop for `reason`: the robot waits, the message says why.
fn halt(reason: HaltReason, solve_time: Duration, message: String) -> Command {
    Command { halt_reason: Some(reason), ..stop(SolverStatus::Halted, solve_time, message) }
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
        let mut c = Controller::new(NmpcConfig::untimed());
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
        let cfg = NmpcConfig::untimed();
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
        let mut c = Controller::new(NmpcConfig::untimed());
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

    /// The goal inside a U of posts that opens away from the robot: bending the line finds
    /// no passable side (the way in is from beyond the goal); the route planner goes round
    /// the U and in, and the robot drives it to the goal keeping d_safe.
    #[test]
    fn a_route_round_a_u_to_the_goal_is_found_and_driven() {
        let mut cfg = NmpcConfig::untimed();
        cfg.reference.goal = [3.0, 0.0, 0.0];
        cfg.constraints.x_max_m = 5.0;
        cfg.constraints.y_min_m = -2.5;
        cfg.constraints.y_max_m = 2.5;
        let mut posts = Vec::new();
        for k in 0..=7 {
            posts.push(Obstacle::fixed(2.2, -1.05 + 0.3 * k as f64, 0.15));
        }
        for k in 1..=5 {
            posts.push(Obstacle::fixed(2.2 + 0.3 * k as f64, -1.05, 0.15));
            posts.push(Obstacle::fixed(2.2 + 0.3 * k as f64, 1.05, 0.15));
        }
        let mut c = Controller::new(cfg);
        let mut pose = State::default();
        let mut least = f64::INFINITY;
        let mut reached = false;
        for _ in 0..1500 {
            let cmd = c.step(pose, &posts);
            if cmd.status == SolverStatus::GoalReached {
                reached = true;
                break;
            }
            assert!(matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable), "at {pose:?}: {cmd:?}");
            pose = crate::model::step(pose, cmd.control, 0.1);
            for o in &posts {
                least = least.min((pose.x - o.center[0]).hypot(pose.y - o.center[1]) - o.radius);
            }
        }
        assert!(reached, "goal not reached: at {pose:?}");
        assert!(c.routed(), "the configured line was followed; clearance {least:.3}, at {pose:?}");
        assert!(least >= 0.5 - 1e-3, "clearance {least:.3} m");
    }

    /// A person walking at the robot along its line, 0.25 m to the side, at 0.3 m/s: the
    /// path bends round where they will meet, early, and d_safe holds throughout.
    #[test]
    fn a_head_on_walker_is_passed_at_d_safe() {
        let cfg = NmpcConfig::untimed();
        let mut c = Controller::new(cfg);
        let mut pose = State::default();
        let mut person = Obstacle { center: [5.5, -0.25], velocity: [-0.3, 0.0], radius: 0.2 };
        let mut least = f64::INFINITY;
        let mut aside = None;
        for _ in 0..400 {
            let cmd = c.step(pose, &[person]);
            if cmd.status == SolverStatus::GoalReached {
                break;
            }
            pose = crate::model::step(pose, cmd.control, 0.1);
            person.center[0] += person.velocity[0] * 0.1;
            let d = (pose.x - person.center[0]).hypot(pose.y - person.center[1]) - person.radius;
            least = least.min(d);
            if d <= 1.5 && aside.is_none() {
                aside = Some(pose.y);
            }
        }
        assert!(least >= 0.5 - 0.02, "clearance to the person {least:.3} m");
        // Early: already aside when they are 1.5 m away (planned round where they stand:
        // 0.11 m aside then).
        let aside = aside.expect("met");
        assert!(aside >= 0.2, "{aside:.3} m aside at 1.5 m");
    }

    #[test]
    fn a_blocked_corridor_is_a_halt() {
        let mut cfg = NmpcConfig::untimed();
        cfg.constraints.y_min_m = -0.8;
        cfg.constraints.y_max_m = 0.8;
        let mut c = Controller::new(cfg);
        let wall = [Obstacle::fixed(2.0, 0.45, 0.1), Obstacle::fixed(2.0, -0.45, 0.1)];
        let cmd = c.step(State::default(), &wall);
        assert_eq!((cmd.status, cmd.control), (SolverStatus::Halted, Control::ZERO));
        assert!(cmd.message.contains("no passable side"), "{}", cmd.message);
        assert_eq!(cmd.halt_reason, Some(HaltReason::NoRoute));
        let cmd = c.step(State::default(), &wall[1..]);
        assert!(matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable), "{cmd:?}");
    }
}
