//! # safenav NMPC
//!
//! The paper's collision-avoidance NMPC (Sec. 3.2) as the `nmpc` service: every
//! `loop.period_ms` (98 ms, 2 ms inside the watchdog's 100 ms command deadline) it solves a
//! horizon of `N` steps from the latest fresh `StateEstimate` and publishes a
//! `ControlCommand` on `safenav/control/command`: the first control, `valid_until_ns` =
//! publish time + 100 ms, the predicted poses, the status, the cost, the solve time and the
//! iterations.
//!
//! ## The problem
//! Unicycle, explicit Euler, Δt = 0.1 s: `x⁺ = x + v cos θ Δt`, `y⁺ = y + v sin θ Δt`,
//! `θ⁺ = θ + ω Δt`. Cost `Σ_{k=1..N} ‖x_k − x^r_k‖²_A + Σ_{k=0..N−1} ‖u_k − u^r_k‖²_B +
//! λ Σ_{k=1..N} Σ_i φ(d_{i,k})`, A = diag(1, 1, 0.1), B = diag(0.1, 0.5), λ = 60,
//! `φ(d) = (1/(d+0.1))² + 10 e^(−d)`; `d_{i,k}` = distance from the predicted robot position
//! to obstacle i's surface (centre distance − radius − robot radius), the obstacle predicted
//! at `c + v·k·Δt`. Constraints `d_{i,k} ≥ d_safe = 0.5 m`, `0 ≤ x ≤ 4`, `−2 ≤ y ≤ 2`,
//! `|v| ≤ 0.15`, `|ω| ≤ 0.8`. Every number is a config key ([`config`]).
//!
//! ## The deployed formulation, and why
//! Taken literally the cost parks the robot at the start: λ·|φ′(0.9 m)| ≈ 364 against a
//! tracking gradient of at most a few per stage, and with obstacles on the start–goal line a
//! local solve from the straight line stops in front of the first one (nothing breaks the
//! symmetry; at v = 0 the heading does not move the robot to first order, so a Gauss–Newton
//! iteration cannot even see a way round). Three changes, each small, make the paper's
//! behaviour (pass close, reach the goal, halt only when no path exists) reproducible:
//!
//! 1. **C¹ influence cutoff on φ** (`cost.potential_cutoff_m` = 0.52 m): below it
//!    `φ(d) − φ(d_c) − φ′(d_c)(d − d_c)`, beyond it 0. The paper's φ, curvature included,
//!    still acts where it matters, in the band just outside `d_safe`, as a stiff cushion that
//!    keeps the robot off the hard constraint; it no longer pushes at a distance. The band is
//!    thin on purpose: with λ = 60 any active φ outweighs tracking, so the robot settles at
//!    the cutoff, and the path error can stay near its geometric floor (1.15× allowed) only
//!    if the cutoff is close to `d_safe`.
//! 2. **A reference replanned around the tracked obstacles** ([`planner`]): each period the
//!    path (start → waypoints → goal) is bent around the obstacles, inflated to
//!    `d_safe + margin` (0.02 m), on the side that minimises `∫ e² ds` (the quantity the path
//!    RMSE measures); overlapping obstacles form groups passed as one; slopes are limited
//!    and valleys rounded (`bend_radius_m`) so the robot can follow; a side, once taken, is
//!    kept unless the other is 25 % better, and the robot keeps right (`preferred_side`) unless
//!    the left is 15 % better: a fixed convention, so that a centimetre of tracking noise
//!    when the first obstacle on the line is seen does not pick the side, and what is met
//!    later is expected on the side already taken. This breaks the symmetric local minimum
//!    deterministically and decides with all tracked obstacles in view, not only those
//!    inside the 2 s horizon. If no side of some group fits in the workspace, or the goal
//!    is within `d_safe` of an obstacle, the corridor is blocked: **Halted**.
//! 3. **A reference the robot can drive** ([`reference::follow_line`]): `u^r` and the
//!    headings of `x^r` are a pure-pursuit follower rolled out from the current pose along
//!    the replanned path (turning along an obstacle's band, in place if need be, where it
//!    would enter it), the positions of `x^r` the path's points where the follower is. So
//!    `u^r` carries the turning needed and B (ω weight 0.5) does not make the NMPC postpone a
//!    turn until it is wedged against an obstacle's margin, where over a 1–2 s horizon
//!    standing still is cheaper than turning away.
//!
//! The NMPC still optimises the paper's cost with its hard constraints; the replanned
//! reference only decides where "the reference" is.
//!
//! ## The solver
//! Sequential quadratic programming with a generalised Gauss–Newton Hessian ([`sqp`]), each
//! QP solved by clarabel ([`qp`]): iterates are roll-outs (dynamics exact), the QP is posed
//! in the sparse full space of state and control deviations, obstacle distances are
//! linearised (a supporting half-plane of the inflated disc: conservative) with one slack
//! per stage (L1 + quadratic penalty) so that every QP is feasible; a line search on the
//! matching merit accepts steps. One real-time iteration per control step from the shifted
//! previous solution; when its full step is not feasible it iterates further (up to
//! `solver.max_iterations`); when the plan stalls (it would stand still where the reference
//! moves) it gets the rest of the step's QP budget, alternately to converge the warm start
//! and to try a start from the reference controls, keeping the lower objective. Caps:
//! `solver.max_iterations` (3) QPs and `solver.time_limit_ms` (40 ms) per step. Outcomes:
//! - **Solved / Acceptable**: converged / a feasible iterate reached by a QP step: apply u₀.
//! - **Halted** (stop): the constraints need slack beyond `infeasibility_tolerance_m` (a true
//!   infeasibility: e.g. someone walks at the robot faster than it can back away), or the
//!   planner finds the corridor blocked. The next period solves again; when the blocker
//!   leaves the robot moves on.
//! - **Failed** (stop): no QP step succeeded in time, a QP failed, or the iterate is not
//!   feasible at the cap. Never a guess.
//! - **NoInput** (stop): no estimate yet, older than `loop.estimate_max_age_ms` (250 ms),
//!   flagged `stale::ESTIMATE`, or not finite.
//! - **GoalReached** (stop): within `reference.goal_tolerance_m` of the goal.
//!
//! Clarabel's solver objects are built once per QP shape (horizon, number of obstacles that
//! can matter, reachable position bounds) and updated in place afterwards; the controller's
//! buffers are reused, so the steady-state loop does not allocate for the QP data.
//!
//! ## Service
//! Subscribes `StateEstimate`; a WaitSet interval of `loop.period_ms` runs the control step
//! from the latest estimate (tracks predicted to now with their velocities). Publishes
//! `ControlCommand` with `header.source_stamp_ns` = the estimate's `source_stamp_ns`,
//! `header.trigger_stamp_ns` = the estimate's `stamp_ns`, `valid_until_ns` set from the
//! clock just before publishing. The path starts at the first valid estimate's pose.
//!
//! ## Health counters
//! `counters = [solved commands, halts, failures (Failed or NoInput), deadline overruns
//! (a command more than loop.command_valid_ms after the previous one)]`.
//!
//! ## Config (TOML, every key optional; `config/nmpc.toml` lists the defaults)
//! ```toml
//! [loop]
//! period_ms = 98
//! command_valid_ms = 100
//! estimate_max_age_ms = 250
//! [model]
//! dt_s = 0.1
//! horizon = 20
//! robot_radius_m = 0.0
//! [cost]
//! state_weights = [1.0, 1.0, 0.1]
//! control_weights = [0.1, 0.5]
//! lambda = 60.0
//! potential = "cutoff"          # or "literal", "none"
//! potential_cutoff_m = 0.52
//! [constraints]
//! d_safe_m = 0.5
//! x_min_m = 0.0
//! x_max_m = 4.0
//! y_min_m = -2.0
//! y_max_m = 2.0
//! v_max_mps = 0.15
//! omega_max_radps = 0.8
//! escape_inside_d_safe = true
//! [reference]
//! speed_mps = 0.15
//! goal = [4.0, 0.0, 0.0]
//! waypoints = []
//! goal_tolerance_m = 0.05
//! lookahead_m = 0.1
//! [planner]
//! margin_m = 0.02
//! slope = 1.0
//! resolution_m = 0.02
//! lookahead_m = 4.0
//! hysteresis = 0.25
//! bend_radius_m = 0.25
//! preferred_side = "right"
//! preference = 0.15
//! [solver]
//! max_iterations = 3
//! real_time = true
//! time_limit_ms = 40
//! step_tolerance = 1e-4
//! slack_weight = 1e4
//! infeasibility_tolerance_m = 1e-3
//! qp_max_iterations = 40
//! qp_tolerance = 1e-6
//! ```
//!
//! ## One problem from the command line
//! [`solve_instance_json`] backs `safenav nmpc solve --instance FILE.json [--json]
//! [--deployed]`; the format and the objective convention are in [`instance`].
//!
//! ## Exit codes
//! 0 on SIGTERM/SIGINT, 69 when iceoryx2 is unavailable, 78 on a bad config.

pub mod config;
pub mod controller;
pub mod cost;
pub mod instance;
pub mod metrics;
pub mod model;
pub mod planner;
pub mod problem;
pub mod qp;
pub mod reference;
pub mod route;
pub mod service;
pub mod sim;
pub mod sqp;

pub use config::NmpcConfig;
pub use controller::{Command, Controller};
pub use instance::{SOLVE_HELP, solve_instance_json};
pub use problem::{
    Bounds, ConstraintMode, Control, Obstacle, Potential, Problem, Solution, SqpSettings, SqpStatus, State, Weights,
};
pub use sqp::Sqp;

/// Longest horizon the service and the command message carry.
pub const MAX_HORIZON: usize = 40;
