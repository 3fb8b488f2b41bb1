//! In-process closed loops (no processes, no IPC): the controller commands, a unicycle
//! integrated exactly (arcs, 10 sub-steps per period) moves, obstacles appear, move and
//! leave on schedule. For the tests and the benchmark.

use crate::config::NmpcConfig;
use crate::controller::Controller;
use crate::metrics::path_error;
use crate::model::exact_motion;
use crate::problem::{Obstacle, State};
use ipc_types::SolverStatus;
use std::time::Duration;

/// An obstacle of a scenario: present from `appear_s` until `leave_s`, moving with its
/// velocity from `center` (its position at `appear_s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scheduled {
    pub obstacle: Obstacle,
    pub appear_s: f64,
    pub leave_s: f64,
}

impl Scheduled {
    pub fn always(o: Obstacle) -> Self {
        Self { obstacle: o, appear_s: 0.0, leave_s: f64::INFINITY }
    }

    /// Where it is at `t`, if it is there.
    pub fn at(&self, t: f64) -> Option<Obstacle> {
        (t >= self.appear_s && t < self.leave_s).then(|| {
            let mut o = self.obstacle;
            o.center = o.at_time(t - self.appear_s);
            o
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: &'static str,
    pub start: State,
    pub obstacles: Vec<Scheduled>,
    /// Give up after this long (s).
    pub max_time_s: f64,
}

/// What a closed-loop run produced.
#[derive(Debug, Clone, Default)]
pub struct Run {
    /// The robot's positions at every sub-step.
    pub trajectory: Vec<[f64; 2]>,
    /// The status of every control step.
    pub statuses: Vec<SolverStatus>,
    /// When the controller first reported GoalReached (s).
    pub time_to_goal: Option<f64>,
    /// Least distance from the robot to any present obstacle's surface, at every sub-step.
    pub min_clearance: f64,
    pub solve_times: Vec<Duration>,
    pub iterations: Vec<u32>,
    /// Control steps whose command was a stop before the goal (Halted, Failed, NoInput).
    pub stops: usize,
    pub final_state: State,
}

impl Run {
    /// `(rmse, mean, max)` of the path against the straight line start → goal.
    pub fn path_error(&self, start: State, goal: State) -> (f64, f64, f64) {
        path_error(&self.trajectory, start.position(), goal.position())
    }

    pub fn count(&self, s: SolverStatus) -> usize {
        self.statuses.iter().filter(|x| **x == s).count()
    }
}

/// The paper's experiment: start (0, 0, 0), goal (4, 0, 0), two leg-sized obstacles
/// (r = 0.1 m) on the line at x = 1 and 2, and a person (r = 0.15 m) who steps in near
/// (3, 0.4) two seconds after the start.
pub fn experiment() -> Scenario {
    Scenario {
        name: "experiment",
        start: State::default(),
        obstacles: vec![
            Scheduled::always(Obstacle::fixed(1.0, 0.0, 0.1)),
            Scheduled::always(Obstacle::fixed(2.0, 0.0, 0.1)),
            Scheduled { obstacle: Obstacle::fixed(3.0, 0.4, 0.15), appear_s: 2.0, leave_s: f64::INFINITY },
        ],
        max_time_s: 90.0,
    }
}

/// Radius of the circle around a 0.5 m cube: half its diagonal, so that a clearance to the
/// circle is a lower bound of the clearance to the cube whatever its orientation.
pub const CUBE_RADIUS: f64 = 0.5 * std::f64::consts::SQRT_2 / 2.0;

/// The paper's simulation: three 0.5 m cubes on the line at x = 1, 2, 3.
pub fn simulation() -> Scenario {
    Scenario {
        name: "simulation",
        start: State::default(),
        obstacles: (1..=3).map(|i| Scheduled::always(Obstacle::fixed(i as f64, 0.0, CUBE_RADIUS))).collect(),
        max_time_s: 90.0,
    }
}

/// The reference case: three r = 0.1 m obstacles on the line at x = 1, 2, 3.
pub fn three_posts() -> Scenario {
    Scenario {
        name: "three posts",
        start: State::default(),
        obstacles: (1..=3).map(|i| Scheduled::always(Obstacle::fixed(i as f64, 0.0, 0.1))).collect(),
        max_time_s: 90.0,
    }
}

/// A person crossing the line at 0.1 m/s from above while the robot passes a post.
pub fn crossing() -> Scenario {
    Scenario {
        name: "crossing",
        start: State::default(),
        obstacles: vec![
            Scheduled::always(Obstacle::fixed(1.0, 0.0, 0.1)),
            Scheduled {
                obstacle: Obstacle { center: [2.6, 1.6], velocity: [0.0, -0.1], radius: 0.15 },
                appear_s: 0.0,
                leave_s: 60.0,
            },
        ],
        max_time_s: 90.0,
    }
}

/// Ten scattered obstacles.
pub fn cluttered() -> Scenario {
    let at = [
        (0.8, 0.35),
        (1.5, -0.45),
        (2.2, 0.4),
        (2.9, -0.35),
        (3.4, 0.6),
        (1.1, 1.5),
        (1.9, -1.6),
        (2.6, 1.6),
        (0.5, -1.3),
        (3.3, -1.5),
    ];
    Scenario {
        name: "cluttered",
        start: State::default(),
        obstacles: at.iter().map(|&(x, y)| Scheduled::always(Obstacle::fixed(x, y, 0.06))).collect(),
        max_time_s: 90.0,
    }
}

/// Runs `scenario` with a controller built from `cfg` until GoalReached or the time cap.
pub fn run(scenario: &Scenario, cfg: &NmpcConfig) -> Run {
    let mut ctl = Controller::new(cfg.clone());
    let dt = cfg.model.dt_s;
    let sub = 10;
    let mut state = scenario.start;
    let mut out = Run { min_clearance: f64::INFINITY, ..Run::default() };
    out.trajectory.push(state.position());
    let mut obstacles = Vec::new();
    let robot_r = cfg.model.robot_radius_m;
    let steps = (scenario.max_time_s / dt).ceil() as usize;
    for i in 0..steps {
        let t = i as f64 * dt;
        obstacles.clear();
        obstacles.extend(scenario.obstacles.iter().filter_map(|o| o.at(t)));
        let cmd = ctl.step(state, &obstacles);
        out.statuses.push(cmd.status);
        out.solve_times.push(cmd.solve_time);
        out.iterations.push(cmd.iterations);
        if cmd.status == SolverStatus::GoalReached {
            out.time_to_goal = Some(t);
            break;
        }
        if !matches!(cmd.status, SolverStatus::Solved | SolverStatus::Acceptable) {
            out.stops += 1;
        }
        let s0 = state;
        for j in 1..=sub {
            let tau = dt * j as f64 / sub as f64;
            state = exact_motion(s0, cmd.control, tau);
            out.trajectory.push(state.position());
            // Clearance along the motion, against the obstacles' true positions.
            for o in scenario.obstacles.iter().filter_map(|o| o.at(t + tau)) {
                let d = (state.x - o.center[0]).hypot(state.y - o.center[1]) - o.radius - robot_r;
                out.min_clearance = out.min_clearance.min(d);
            }
        }
    }
    out.final_state = state;
    out
}
