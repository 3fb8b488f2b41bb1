//! The NMPC's per-run configuration: goal and waypoints from the scenario, the workspace
//! from its arena; everything else the service's defaults (`config/nmpc.toml`).

use safenav_sim::scenario::Scenario;

pub fn for_scenario(sc: &Scenario) -> String {
    let start = [sc.robot.start[0], sc.robot.start[1]];
    let goal = sc.goal.waypoints.last().copied().unwrap_or(start);
    let via = &sc.goal.waypoints[..sc.goal.waypoints.len().saturating_sub(1)];
    let via: Vec<String> = via.iter().map(|w| format!("[{:?}, {:?}]", w[0], w[1])).collect();
    // The workspace: the arena less the robot's footprint, never cutting off start or goal.
    let m = sc.robot.radius_m + 0.1;
    let (a, b) = (sc.arena.min, sc.arena.max);
    let lo = |edge: f64, p: [f64; 2], k: usize| (edge + m).min(p[k].min(start[k]) - 0.05);
    let hi = |edge: f64, p: [f64; 2], k: usize| (edge - m).max(p[k].max(start[k]) + 0.05);
    format!(
        "[reference]\nspeed_mps = {:?}\ngoal = [{:?}, {:?}, 0.0]\nwaypoints = [{}]\ngoal_tolerance_m = {:?}\n\n\
         [constraints]\nx_min_m = {:?}\nx_max_m = {:?}\ny_min_m = {:?}\ny_max_m = {:?}\n",
        sc.goal.reference_speed_mps,
        goal[0],
        goal[1],
        via.join(", "),
        (sc.goal.tolerance_m / 2.0).max(0.02),
        lo(a[0], goal, 0),
        hi(b[0], goal, 0),
        lo(a[1], goal, 1),
        hi(b[1], goal, 1),
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_experiment_keeps_start_and_goal_inside_the_workspace() {
        let sc: safenav_sim::scenario::Scenario = safenav_runtime::config::parse(
            "[goal]\nwaypoints = [[2.0, 1.0], [4.0, 0.0]]\n[arena]\nmin = [-1.0, -2.0]\nmax = [5.0, 2.0]\n",
            std::path::Path::new("s.toml"),
        )
        .unwrap();
        let text = super::for_scenario(&sc);
        assert!(text.contains("goal = [4.0, 0.0, 0.0]") && text.contains("waypoints = [[2.0, 1.0]]"), "{text}");
        assert!(text.contains("x_min_m = -0.7") && text.contains("x_max_m = 4.7"), "{text}");
    }
}
