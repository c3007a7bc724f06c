//! The scenario as the companion's mission (wire SITL flies the `osprey fly` code path, so
//! the scenario must become what a real flight is given): take-off to the scenario's height,
//! its figure as one leg and a hover to its end, the arm reference as `joints` tasks at
//! 20 Hz, and its payload events as the mission's pick and drop.

use nalgebra::Vector3;
use osprey::runtime::mission::{
    ArmTask, LegSpec, MissionFile, PreflightSpec, TakeoffSpec, TaskKind,
};

use crate::fast::Scenario;
use crate::fast::scenario::FigureSpec;

/// The scenario as a mission starting at `start` (the vehicle on the ground).
pub fn mission_for(scenario: &Scenario, start: &Vector3<f64>) -> MissionFile {
    let up = scenario.takeoff.duration_s;
    // The figure, then a hover at rest until the scenario's end (`Scenario::end_hold_s`).
    let figure_s = scenario.figure_s().max(0.1);
    let leg = match &scenario.figure {
        FigureSpec::Hover => LegSpec::Hover {
            duration_s: figure_s,
        },
        FigureSpec::Lemniscate {
            half_x_m,
            half_y_m,
            period_s,
            ramp_s,
        } => LegSpec::Lemniscate {
            half_x_m: *half_x_m,
            half_y_m: *half_y_m,
            period_s: *period_s,
            ramp_s: *ramp_s,
            duration_s: figure_s,
        },
        FigureSpec::Minsnap { segment_s, .. } => LegSpec::Minsnap {
            waypoints: scenario
                .waypoints()
                .iter()
                .map(|w| [w.x, w.y, w.z])
                .collect(),
            segment_s: segment_s.clone(),
        },
    };
    // Then hover at rest (at least `end_hold_s`; a minimum-snap figure that ends before
    // the scenario does holds until its end) before the mission lands.
    let leg_s = match &leg {
        LegSpec::Hover { duration_s } | LegSpec::Lemniscate { duration_s, .. } => *duration_s,
        LegSpec::Minsnap { segment_s, .. } => segment_s.iter().sum(),
    };
    let hold_s = scenario.end_hold_s.max(scenario.duration_s - up - leg_s);
    let mut trajectory = vec![leg];
    if hold_s > 1e-9 {
        trajectory.push(LegSpec::Hover { duration_s: hold_s });
    }
    let n = (scenario.duration_s * 20.0).ceil() as usize;
    let arm = (0..=n)
        .map(|i| {
            let t = i as f64 / 20.0;
            ArmTask {
                t_s: t,
                task: TaskKind::Joints,
                goal_rad: Some(scenario.arm.reference(t).0),
                offset_m: [0.0; 3],
            }
        })
        .collect::<Vec<_>>();
    // The scenario's payload events as the mission's pick and drop (they keep the arm's
    // pose; the companion's log then shows the payload in its 3-D scene while it is held).
    let mut arm = arm;
    for ev in &scenario.payload {
        arm.push(ArmTask {
            t_s: ev.t_s,
            task: match ev.action {
                crate::fast::scenario::PayloadAction::Pick => TaskKind::Pick,
                crate::fast::scenario::PayloadAction::Drop => TaskKind::Drop,
            },
            goal_rad: None,
            offset_m: [0.0; 3],
        });
    }
    arm.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    MissionFile {
        name: scenario.name.clone(),
        description: scenario.description.clone(),
        preflight: PreflightSpec::default(),
        takeoff: TakeoffSpec {
            height_m: scenario.takeoff.height_m - start.z,
            duration_s: up,
            yaw_rad: 0.0,
        },
        trajectory,
        arm,
    }
}
