//! In-process closed loops of the deployed controller (no processes): the paper's
//! experiment and simulation scenarios, and halt / resume at a blocked corridor.
//!
//! Each step the controller gets the true pose and obstacles; the unicycle then moves under
//! its command for 0.1 s along exact arcs (the controller predicts with Euler steps), and
//! the clearance is measured at ten points of every step against the true obstacles.

use ipc_types::SolverStatus;
use safenav_nmpc::metrics::error_floor;
use safenav_nmpc::sim::{self, Run, Scenario, Scheduled};
use safenav_nmpc::{NmpcConfig, Obstacle, State};

/// The deployed configuration, with a time cap that a debug build can meet (the cap is a
/// real-time safeguard; these tests are about behaviour, not speed).
fn config() -> NmpcConfig {
    let mut c = NmpcConfig::default();
    c.solver.time_limit_ms = 5_000;
    c
}

/// Runs a scenario and checks: goal reached, clearance never below d_safe, path RMSE
/// within 1.15 × the floor of its final (static) obstacles. Returns the run and the floor.
fn reaches_goal_safely_and_tightly(sc: &Scenario) -> (Run, f64) {
    let cfg = config();
    let goal = cfg.goal();
    let run = sim::run(sc, &cfg);
    let (rmse, mean, max) = run.path_error(sc.start, goal);
    let last: Vec<Obstacle> = sc.obstacles.iter().map(|o| o.obstacle).collect();
    let (floor, floor_mean) = error_floor(&last, cfg.constraints.d_safe_m, sc.start.position(), goal.position());
    println!(
        "{}: goal at {:?} s, min clearance {:.4} m, path RMSE {rmse:.4} m (floor {floor:.4}, ratio {:.3}), mean {mean:.4} (floor {floor_mean:.4}), max {max:.3}, stops {}",
        sc.name,
        run.time_to_goal,
        run.min_clearance,
        rmse / floor,
        run.stops
    );
    assert!(run.time_to_goal.is_some(), "{}: goal not reached; ended at {:?}", sc.name, run.final_state);
    assert!(run.min_clearance >= cfg.constraints.d_safe_m, "{}: clearance {} < d_safe", sc.name, run.min_clearance);
    assert!(rmse <= 1.15 * floor, "{}: path RMSE {rmse:.4} > 1.15 × floor {floor:.4}", sc.name);
    assert_eq!(run.stops, 0, "{}: the controller stopped on the way: {:?}", sc.name, run.statuses);
    (run, floor)
}

#[test]
fn paper_experiment_two_posts_and_a_person() {
    let sc = sim::experiment();
    let (run, floor) = reaches_goal_safely_and_tightly(&sc);
    // The person at (3, 0.4) makes passing below (y < 0) the better side; the floor says so.
    assert!(floor < 0.42, "{floor}");
    let lowest = run.trajectory.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
    assert!(lowest < -0.5, "passed below: lowest y {lowest}");
}

#[test]
fn paper_simulation_three_cubes() {
    reaches_goal_safely_and_tightly(&sim::simulation());
}

#[test]
fn halts_at_a_blocked_corridor_and_resumes_when_the_blocker_leaves() {
    // A 1.6 m wide corridor, two people across it at x = 2: no side is passable with 0.5 m
    // to spare. One leaves after 8 s.
    let mut cfg = config();
    cfg.constraints.y_min_m = -0.8;
    cfg.constraints.y_max_m = 0.8;
    let sc = Scenario {
        name: "blocked corridor",
        start: State::default(),
        obstacles: vec![
            Scheduled::always(Obstacle::fixed(2.0, 0.45, 0.1)),
            Scheduled { obstacle: Obstacle::fixed(2.0, -0.45, 0.1), appear_s: 0.0, leave_s: 8.0 },
        ],
        max_time_s: 80.0,
    };
    let run = sim::run(&sc, &cfg);
    let halted = run.statuses.iter().take_while(|s| **s == SolverStatus::Halted).count();
    println!("halted for {halted} steps, then {:?}; goal at {:?} s", run.statuses.get(halted), run.time_to_goal);
    assert_eq!(halted, 80, "halted until the blocker left: {:?}", &run.statuses[..halted + 3]);
    // A halt is a zero command: the robot has not moved.
    let still = &run.trajectory[..=halted * 10];
    assert!(still.iter().all(|p| *p == [0.0, 0.0]), "moved while halted");
    assert!(matches!(run.statuses[halted], SolverStatus::Solved | SolverStatus::Acceptable));
    assert!(run.time_to_goal.is_some(), "did not resume to the goal: {:?}", run.final_state);
    assert!(run.min_clearance >= cfg.constraints.d_safe_m, "{}", run.min_clearance);
    assert!(run.trajectory.iter().all(|p| p[1].abs() <= 0.8 + 1e-6), "left the corridor");
}

#[test]
fn halts_when_a_person_walks_into_it_and_moves_on_when_they_leave() {
    // Someone walks straight at the robot faster than it can back away (0.3 m/s against
    // v_max = 0.15), then leaves: no plan keeps d_safe to where they will be, the QP needs
    // slack, and that is Halted (a stop), not a guess; afterwards the robot moves on.
    let cfg = config();
    let sc = Scenario {
        name: "walk-in",
        start: State::default(),
        obstacles: vec![Scheduled {
            obstacle: Obstacle { center: [1.6, 0.0], velocity: [-0.3, 0.0], radius: 0.15 },
            appear_s: 1.0,
            leave_s: 6.0,
        }],
        max_time_s: 60.0,
    };
    let run = sim::run(&sc, &cfg);
    let first_halt = run.statuses.iter().position(|s| *s == SolverStatus::Halted);
    println!("first halt at step {first_halt:?}; goal at {:?} s", run.time_to_goal);
    let first_halt = first_halt.expect("halted while the person came too close");
    let resumed =
        run.statuses[first_halt..].iter().position(|s| *s == SolverStatus::Solved || *s == SolverStatus::Acceptable);
    assert!(resumed.is_some(), "never resumed");
    assert!(run.time_to_goal.is_some(), "did not reach the goal after the person left: {:?}", run.final_state);
}
