//! Scenario files (`config/scenarios/*.toml`): the world, the robot, its goal, the sensors'
//! mounting and noise, and the run's duration. Every key except the obstacles' has a
//! default, but `goal.waypoints` needs at least one point (the goal), so an empty scenario
//! is an error. An error names the file, line and key.
//!
//! ```toml
//! name = "experiment"
//! duration_s = 90.0
//! [robot]
//! start = [0.0, 0.0, 0.0]        # x (m), y (m), yaw (deg)
//! radius_m = 0.2
//! [goal]
//! waypoints = [[4.0, 0.0]]       # the reference path runs start → waypoints
//! reference_speed_mps = 0.15
//! [arena]
//! min = [-1.0, -2.0]
//! max = [5.0, 2.0]
//! [[obstacles]]
//! shape = "circle"               # or "box" with size = [w, h] and yaw_deg
//! center = [1.0, 0.0]
//! radius_m = 0.1
//! [[people]]
//! path = [[3.0, 1.5], [3.0, 0.3]]
//! speed_mps = 0.3
//! appear_s = 12.0
//! leave_s = 1e9
//! ```

use crate::robot::RobotParams;
use crate::world::{Motion, Obstacle, Shape, Walker, World};
use ipc_types::Pose2D;
use safenav_runtime::config::{Config, Invalid, non_negative, positive};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSection {
    /// x (m), y (m), yaw (degrees).
    pub start: [f64; 3],
    pub radius_m: f64,
    pub wheel_base_m: f64,
    pub wheel_radius_m: f64,
    pub actuator_lag_s: f64,
    pub slip_sigma: f64,
}

impl Default for RobotSection {
    fn default() -> Self {
        let p = RobotParams::default();
        Self {
            start: [0.0; 3],
            radius_m: p.radius_m,
            wheel_base_m: p.wheel_base_m,
            wheel_radius_m: p.wheel_radius_m,
            actuator_lag_s: p.actuator_lag_s,
            slip_sigma: p.slip_sigma,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GoalSection {
    pub waypoints: Vec<[f64; 2]>,
    pub reference_speed_mps: f64,
    /// The goal counts as reached within this distance (m).
    pub tolerance_m: f64,
}

impl Default for GoalSection {
    fn default() -> Self {
        Self { waypoints: Vec::new(), reference_speed_mps: 0.15, tolerance_m: 0.1 }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArenaSection {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Default for ArenaSection {
    fn default() -> Self {
        Self { min: [-3.0, -3.0], max: [3.0, 3.0] }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    Circle,
    Box,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSection {
    pub shape: ShapeKind,
    pub center: [f64; 2],
    #[serde(default)]
    pub radius_m: f64,
    /// Box width (along its x) and depth (m).
    #[serde(default)]
    pub size: [f64; 2],
    #[serde(default)]
    pub yaw_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonSection {
    pub path: Vec<[f64; 2]>,
    #[serde(default = "person_radius")]
    pub radius_m: f64,
    #[serde(default = "person_speed")]
    pub speed_mps: f64,
    #[serde(default)]
    pub appear_s: f64,
    #[serde(default = "forever")]
    pub leave_s: f64,
    #[serde(default)]
    pub patrol: bool,
}

fn person_radius() -> f64 {
    0.2
}
fn person_speed() -> f64 {
    0.3
}
fn forever() -> f64 {
    1e9
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub duration_s: f64,
    pub seed: u64,
    pub robot: RobotSection,
    pub goal: GoalSection,
    pub arena: ArenaSection,
    pub obstacles: Vec<ObstacleSection>,
    pub people: Vec<PersonSection>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "unnamed".into(),
            description: String::new(),
            duration_s: 120.0,
            seed: 1,
            robot: RobotSection::default(),
            goal: GoalSection::default(),
            arena: ArenaSection::default(),
            obstacles: Vec::new(),
            people: Vec::new(),
        }
    }
}

impl Config for Scenario {
    fn validate(&self) -> Result<(), Invalid> {
        positive("duration_s", self.duration_s)?;
        positive("robot.radius_m", self.robot.radius_m)?;
        positive("robot.wheel_base_m", self.robot.wheel_base_m)?;
        positive("robot.wheel_radius_m", self.robot.wheel_radius_m)?;
        non_negative("robot.actuator_lag_s", self.robot.actuator_lag_s)?;
        non_negative("robot.slip_sigma", self.robot.slip_sigma)?;
        positive("goal.reference_speed_mps", self.goal.reference_speed_mps)?;
        positive("goal.tolerance_m", self.goal.tolerance_m)?;
        let a = &self.arena;
        if !(a.min[0] < a.max[0] && a.min[1] < a.max[1]) {
            return Err(Invalid::new("arena", "min must be below max in x and y"));
        }
        let inside = |p: [f64; 2]| p[0] > a.min[0] && p[0] < a.max[0] && p[1] > a.min[1] && p[1] < a.max[1];
        if !inside([self.robot.start[0], self.robot.start[1]]) {
            return Err(Invalid::new("robot.start", "lies outside the arena"));
        }
        for (i, w) in self.goal.waypoints.iter().enumerate() {
            if !inside(*w) {
                return Err(Invalid::new(format!("goal.waypoints[{i}]"), "lies outside the arena"));
            }
        }
        for (i, o) in self.obstacles.iter().enumerate() {
            match o.shape {
                ShapeKind::Circle => positive(&format!("obstacles[{i}].radius_m"), o.radius_m)?,
                ShapeKind::Box => {
                    positive(&format!("obstacles[{i}].size[0]"), o.size[0])?;
                    positive(&format!("obstacles[{i}].size[1]"), o.size[1])?;
                }
            }
        }
        for (i, p) in self.people.iter().enumerate() {
            if p.path.is_empty() {
                return Err(Invalid::new(format!("people[{i}].path"), "needs at least one point"));
            }
            positive(&format!("people[{i}].radius_m"), p.radius_m)?;
            non_negative(&format!("people[{i}].speed_mps"), p.speed_mps)?;
            if p.leave_s <= p.appear_s {
                return Err(Invalid::new(format!("people[{i}].leave_s"), "must be after appear_s"));
            }
        }
        if self.obstacles.len() + self.people.len() > ipc_types::MAX_TRUTH_OBSTACLES {
            return Err(Invalid::new(
                "obstacles",
                format!("at most {} obstacles and people in all", ipc_types::MAX_TRUTH_OBSTACLES),
            ));
        }
        // An empty scenario (an empty file, or one without a goal) would run the whole stack
        // for duration_s with the goal at the start: a run that proves nothing.
        if self.goal.waypoints.is_empty() {
            return Err(Invalid::new("goal.waypoints", "needs at least one point: the last one is the goal"));
        }
        Ok(())
    }
}

impl Scenario {
    pub fn world(&self) -> World {
        let mut w = World::with_arena(self.arena.min, self.arena.max);
        let mut id = 1;
        for o in &self.obstacles {
            let shape = match o.shape {
                ShapeKind::Circle => Shape::Circle { radius: o.radius_m },
                ShapeKind::Box => Shape::Box { half: [o.size[0] / 2.0, o.size[1] / 2.0], yaw: o.yaw_deg.to_radians() },
            };
            w.obstacles.push(Obstacle { id, shape, center: o.center, motion: Motion::Static });
            id += 1;
        }
        for p in &self.people {
            w.obstacles.push(Obstacle {
                id,
                shape: Shape::Circle { radius: p.radius_m },
                center: p.path[0],
                motion: Motion::Walking(Walker {
                    radius: p.radius_m,
                    waypoints: p.path.clone(),
                    speed_mps: p.speed_mps,
                    appear_s: p.appear_s,
                    leave_s: p.leave_s,
                    patrol: p.patrol,
                }),
            });
            id += 1;
        }
        w
    }

    pub fn start_pose(&self) -> Pose2D {
        Pose2D { x: self.robot.start[0], y: self.robot.start[1], yaw: self.robot.start[2].to_radians() }
    }

    pub fn robot_params(&self) -> RobotParams {
        RobotParams {
            wheel_base_m: self.robot.wheel_base_m,
            wheel_radius_m: self.robot.wheel_radius_m,
            radius_m: self.robot.radius_m,
            actuator_lag_s: self.robot.actuator_lag_s,
            slip_sigma: self.robot.slip_sigma,
            ..RobotParams::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn parse(t: &str) -> Result<Scenario, String> {
        safenav_runtime::config::parse::<Scenario>(t, Path::new("s.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn a_scenario_builds_its_world() {
        let s = parse(
            "name = \"t\"\n[goal]\nwaypoints = [[2.5, 0.0]]\n[robot]\nstart = [0.0, 0.0, 90.0]\n[[obstacles]]\nshape = \"circle\"\ncenter = [1.0, 0.0]\nradius_m = 0.1\n\
             [[obstacles]]\nshape = \"box\"\ncenter = [2.0, 0.0]\nsize = [0.5, 0.5]\n[[people]]\npath = [[1.0, 1.0], [1.0, -1.0]]\nappear_s = 5.0\n",
        )
        .unwrap();
        let w = s.world();
        assert_eq!(w.obstacles.len(), 3);
        assert_eq!(w.placed(0.0).len(), 2, "the person appears at 5 s");
        assert_eq!(w.placed(6.0).len(), 3);
        assert!((s.start_pose().yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn errors_name_line_and_key() {
        let e = parse("[robot]\nstart = [0.0, 0.0]\n").unwrap_err();
        assert!(e.contains("s.toml:2:") && e.contains("robot.start"), "{e}");
        let e = parse("[[obstacles]]\nshape = \"triangle\"\ncenter = [1.0, 0.0]\n").unwrap_err();
        assert!(e.contains("shape"), "{e}");
        let e = parse("[[obstacles]]\nshape = \"circle\"\ncenter = [1.0, 0.0]\n").unwrap_err();
        assert!(e.contains("obstacles[0].radius_m"), "{e}");
        let e = parse("[goal]\nwaypoints = [[40.0, 0.0]]\n").unwrap_err();
        assert!(e.contains("goal.waypoints[0]"), "{e}");
        let e = parse("[[people]]\npath = []\n").unwrap_err();
        assert!(e.contains("people[0].path"), "{e}");
        let e = parse("duration_s = -1.0\n").unwrap_err();
        assert!(e.contains("duration_s"), "{e}");
        for empty in ["", "name = \"nothing\"\n", "[goal]\nwaypoints = []\n"] {
            let e = parse(empty).unwrap_err();
            assert_eq!(e, "s.toml: key `goal.waypoints`: needs at least one point: the last one is the goal");
        }
    }
}

#[cfg(test)]
mod shipped {
    #[test]
    fn every_shipped_scenario_parses() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let s: super::Scenario = safenav_runtime::config::load(Some(&path)).unwrap_or_else(|e| panic!("{e}"));
                assert!(!s.world().walls.is_empty());
                n += 1;
            }
        }
        assert!(n >= 2);
    }
}
