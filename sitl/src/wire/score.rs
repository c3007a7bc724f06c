//! The wire flight's scorecard: what the companion flew (its ticks, with the arm's desired
//! end effector in the body frame by the plant's own kinematics, as the fast SITL computes
//! it) against the plant's truth at every frame, and the simulator's side of the flight
//! appended to the companion's log so that `osprey review` recomputes the same scorecard
//! from the file alone.

use nalgebra::Vector3;
use osprey::log::sitl as sitl_log;
use osprey::runtime::run::RunReport;
use osprey::scorecard::{self, FlightCounts, FlightSetup, Mode, ScoreTick, Scorecard, TruthSample};

use super::{TruthRow, WireOptions};
use crate::fast::Scenario;
use crate::fc::Personality;
use crate::world::SimWorld;

/// The arm's desired end effector in the body frame at each of the companion's ticks, by the
/// plant's own kinematics (as the fast SITL's scorecard computes it).
pub(super) fn desired_ee_b(
    world: &SimWorld,
    scenario: &Scenario,
    report: &RunReport,
) -> Vec<Vector3<f64>> {
    let t0 = report.flying_from_s.unwrap_or(0.0);
    report
        .trace
        .iter()
        .map(|r| {
            let eta = nalgebra::Vector2::from(scenario.arm.reference(r.t_s - t0).0);
            world
                .with_plant(|p| p.model().end_effector_b(&eta))
                .unwrap_or_else(Vector3::zeros)
        })
        .collect()
}

/// Score the flight and add the simulator's side (truth, setup, scorecard) to its log; a
/// log that cannot take it is noted in the report's errors, not fatal.
pub(super) fn score_and_log(
    scenario: &Scenario,
    opts: &WireOptions,
    personality: Personality,
    mut report: RunReport,
    truth: &[TruthRow],
    ee_b: &[Vector3<f64>],
    wall_s: f64,
) -> (Scorecard, RunReport) {
    let setup = score_setup(scenario, opts, personality);
    let counts = score_counts(&report, wall_s);
    let (ticks, truth_samples) = score_inputs(&report, truth, ee_b);
    let card = scorecard::score_flight(&setup, &counts, &ticks, &truth_samples);
    // The simulator's side of the flight (truth, setup, scorecard) goes into the log, so
    // `osprey review` recomputes this scorecard from the file alone.
    if let Err(e) = sitl_log::append(
        &report.log_path,
        &sitl_log::SitlRecord {
            setup: &setup,
            counts: &counts,
            ticks: &ticks,
            truth: &truth_samples,
            card: &card,
        },
    ) {
        report.errors.push(format!(
            "flight log: the simulator's truth was not added: {e}"
        ));
    }
    (card, report)
}

/// The scorecard's view of the flight: the companion's ticks (with the arm's desired end
/// effector in the body frame) and the truth at every frame.
pub fn score_inputs(
    report: &RunReport,
    truth: &[TruthRow],
    ee_b: &[Vector3<f64>],
) -> (Vec<ScoreTick>, Vec<TruthSample>) {
    let ticks = report
        .trace
        .iter()
        .enumerate()
        .map(|(i, r)| ScoreTick {
            t_s: r.t_s,
            flying: r.flying,
            ref_pos_w_m: Vector3::from(r.ref_pos_w_m),
            att_sp_w_flu: r.att_sp_w_flu,
            mass_est_kg: r.mass_est_kg,
            ee_ref_b_m: ee_b.get(i).copied(),
        })
        .collect();
    let truth = truth
        .iter()
        .map(|t| TruthSample {
            t_s: t.t_s,
            pos_w_m: t.pos_w_m,
            att_w_flu: t.att_w_flu,
            end_effector_w_m: t.end_effector_w_m,
            total_mass_kg: t.total_mass_kg,
            crashed: t.crashed,
        })
        .collect();
    (ticks, truth)
}

/// What the scorecard needs to know about the flight beyond its samples.
pub fn score_setup(scenario: &Scenario, opts: &WireOptions, autopilot: Personality) -> FlightSetup {
    let name = opts.controller.clone();
    let gains = if name == osprey::control::registry::PRIMARY {
        opts.gains.name().to_string()
    } else {
        name.clone()
    };
    FlightSetup {
        scenario: scenario.name.clone(),
        controller: name,
        gains,
        attitude: scenario.autopilot.attitude.name().to_string(),
        autopilot: match (&opts.firmware, autopilot) {
            (Some(f), _) => f.name(),
            (None, Personality::Px4) => "emulated-px4",
            (None, Personality::Ardupilot) => "emulated-ardupilot",
        }
        .into(),
        mode: Mode::Wire,
        seed: opts.seed.unwrap_or(scenario.seed),
        score_from_s: scenario.score_from_s(),
        duration_s: scenario.duration_s,
        pickdrop_window_s: scenario.score.pickdrop_window_s,
    }
}

/// The run's counters for the scorecard.
pub fn score_counts(report: &RunReport, wall_s: f64) -> FlightCounts {
    FlightCounts {
        flying_from_s: report.flying_from_s,
        latency_us: report.latency_us.clone(),
        mocap_age_ms: report.mocap_age_ms.clone(),
        queue_delay_us: report.queue_delay_us.clone(),
        frames_rx: report.frames_rx,
        frames_dropped: report.frames_dropped,
        setpoints_tx: report.setpoints_tx,
        failsafes: report.failsafes.clone(),
        wall_s,
    }
}
