//! `osprey tune`'s core: sweep the mass projection bounds `[m_min, m_max]` of the adaptive
//! mass law (paper eq. 27 with the projection of Sec. IV-B, ref. [38]), its gain ρm, and the
//! robust constants d and ε of eq. (30) over payload cases flown in the fast SITL
//! ([`crate::fast`]), score every setting with one documented cost, and recommend the best.
//!
//! # The sweep: two stages, coordinate-wise
//!
//! A full factorial over five parameters is thousands of flights; the bounds and the gains
//! act on different things (where m̂ may go vs. how fast it goes there), so they are swept in
//! turn:
//!
//! 1. **Bounds** — an `m_min × m_max` grid at the centre gains (this is the heatmap), plus the
//!    paper's experimental bounds [0.8, 1.8] kg at the same gains (the reference every
//!    recommendation is compared with). `m_min` values are factors of the centre (empty
//!    vehicle) mass, `m_max` factors of centre + heaviest payload, so the grid holds both
//!    bounds that contain every true mass and bounds that cut some off.
//! 2. **Gains** — a `ρm × d × ε` grid (factors of the centre gains) at stage 1's best bounds.
//!
//! Every grid value is rounded (bounds to 0.01 kg, gains to 3 significant digits) *before* it
//! is flown, so the config snippet printed is exactly the setting that was scored.
//!
//! # The cost (lower is better)
//!
//! Per flight of a setting on a case:
//!
//! ```text
//! J = 100·rms_pickdrop/m + 100·rms/m + W_PIN·pinned + W_FAILSAFE·n_failsafes + W_CRASH·crashed
//! ```
//!
//! * `rms_pickdrop` — position-error RMS in the `pickdrop_window_s` after every pick and
//!   drop (the scorecard's `pos_rms_pickdrop_m`; 0 for a case without payload events);
//! * `rms` — position-error RMS after take-off (`pos_rms_m`); both in cm by the factor 100;
//! * `pinned` — fraction of controller steps after take-off with m̂ within
//!   `guards.mass_pinned_tol_kg` of a bound: an estimate held at a bound is not estimating;
//! * `n_failsafes` — failsafes raised, except `mass_pinned` (already counted by `pinned`);
//! * `crashed` — 1 if the vehicle crashed.
//!
//! A setting's cost is the mean of J over the cases (the worst case is reported too). A flight
//! that cannot be set up (e.g. a bound the config's validation refuses) makes the setting's
//! cost infinite, with the reason in the CSV. Exact ties — runs whose m̂ never touched the
//! bounds fly bit-identically — go to the narrower bounds: they bound parameter drift (the
//! projection's purpose) more tightly at no measured cost.
//!
//! Everything is deterministic: same spec and config → same costs (wall times aside).
//!
//! # Sharding (`osprey tune --shard I/N`, `osprey tune merge`)
//!
//! Stage 2 is planned from stage 1's result, so a sharded sweep takes two rounds: the shards
//! of stage 1 ([`sweep_part`] without stage-1 runs), their merge ([`merge_parts`]: the whole
//! stage 1, which names the best bounds), the shards of stage 2 planned from that merged
//! stage 1, and their merge: the [`Report`] the unsharded [`sweep`] gives (its CSV byte for
//! byte: every flight is deterministic and scored the same wherever it flew). Within a
//! stage, shard I of N flies the flights `k` (settings-major: setting `k / cases`, case
//! `k mod cases`) with `k mod N = I − 1`. Every part carries a fingerprint of the plan
//! ([`plan_id`]: the sweep as specified and the base config), and merge refuses parts of
//! different plans, a missing or repeated shard, or an incomplete one.
//!
//! # What flies the cases ([`Backend`])
//!
//! By default the fast SITL: the plant and the companion's core in one process, with the
//! emulated inner loop — hundreds of flights a minute. The adaptive gains are only right for
//! the inner loop the vehicle really has, so a sweep can instead fly every case in the wire
//! SITL ([`crate::wire`], the `osprey fly` code path over MAVLink, NatNet and the servo bus)
//! against the emulated autopilot or against real PX4 / ArduPilot SITL firmware flying the
//! same coupled plant (`osprey tune --autopilot px4-sitl:PATH`). Firmware runs lockstep, so
//! those costs are as deterministic as the firmware's own estimator allows; each flight's log
//! (and the firmware's run directory) is kept in the backend's `log_dir`.
//!
//! # Where it lives
//!
//! This file runs the two stages; `spec.rs` holds what a sweep is made of (settings, cases,
//! grids, backends), `score.rs` the cost of one flight, `report.rs` the ranking and its CSV,
//! `shard.rs` the shards and their merge, `heatmap.rs` the stage-1 figure and `identify.rs`
//! what a flight log says about the vehicle (`--from-log`).

pub mod heatmap;
pub mod identify;
mod report;
mod score;
mod shard;
mod spec;

use std::time::Instant;

use osprey::config::Config;
use rayon::prelude::*;

use report::better;
pub use report::{Report, SettingScore, Stage};
pub use score::{
    RunScore, W_CRASH, W_FAILSAFE, W_PIN, fly, pinned_fraction, pinned_fraction_of, run_cost,
    score_flight, score_wire_flight,
};
pub use shard::{
    Merged, PART_FILE, STAGE1_FILE, Shard, TunePart, merge_parts, plan_id, sweep_part,
};
pub use spec::{
    Backend, Case, Centre, Figure, Grid, PAPER_BOUNDS_KG, Setting, SweepSpec, WireBackend,
    round_to, sig3,
};

#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    #[error("tune: {0}")]
    Spec(String),
    #[error("tune: case {case}: {source}")]
    Scenario {
        case: String,
        #[source]
        source: crate::fast::ScenarioError,
    },
    #[error("tune: thread pool: {0}")]
    Pool(String),
}

/// Run the sweep on `threads` worker threads (`None`: one per core), calling `progress` after
/// every flight (from the worker threads).
pub fn sweep(
    spec: SweepSpec,
    base: &Config,
    threads: Option<usize>,
    progress: &(dyn Fn() + Sync),
) -> Result<Report, TuneError> {
    spec.validate()?;
    let started = Instant::now();
    let pool = worker_pool(threads)?;
    let s1 = stage1_settings(&spec);
    let runs1 = fly_part(&spec, base, &pool, &s1, Shard::WHOLE, progress);
    let stage1 = scores(&spec, &s1, strip(runs1));
    let s2 = stage2_settings(&spec, &stage1)?;
    let runs2 = fly_part(&spec, base, &pool, &s2, Shard::WHOLE, progress);
    let stage2 = scores(&spec, &s2, strip(runs2));
    Ok(report(
        spec,
        stage1,
        stage2,
        started.elapsed().as_secs_f64(),
        pool.current_num_threads(),
    ))
}

/// `threads` workers (`None`: one per core).
fn worker_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, TuneError> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        builder = builder.num_threads(n.max(1));
    }
    builder.build().map_err(|e| TuneError::Pool(e.to_string()))
}

/// Stage 1's settings with their stage: the bounds grid, then the paper's bounds.
fn stage1_settings(spec: &SweepSpec) -> Vec<(Setting, Stage)> {
    let all = spec.stage1();
    let n = all.len();
    all.into_iter()
        .enumerate()
        .map(|(i, s)| {
            (
                s,
                if i + 1 == n {
                    Stage::Paper
                } else {
                    Stage::Bounds
                },
            )
        })
        .collect()
}

/// Stage 2's settings: the gain grid at stage 1's best bounds.
fn stage2_settings(
    spec: &SweepSpec,
    stage1: &[SettingScore],
) -> Result<Vec<(Setting, Stage)>, TuneError> {
    Ok(spec
        .stage2(&best_bounds(stage1)?)
        .into_iter()
        .map(|s| (s, Stage::Gains))
        .collect())
}

/// Stage 1's best bounds (at the centre gains): what stage 2 sweeps the gains at.
fn best_bounds(stage1: &[SettingScore]) -> Result<Setting, TuneError> {
    stage1
        .iter()
        .filter(|s| s.stage == Stage::Bounds)
        .min_by(|a, b| better(a, b))
        .map(|s| s.setting)
        .ok_or_else(|| TuneError::Spec("the bounds grid is empty".into()))
}

/// Fly `shard`'s flights of `settings` × cases (settings-major index `k`), in parallel.
fn fly_part(
    spec: &SweepSpec,
    base: &Config,
    pool: &rayon::ThreadPool,
    settings: &[(Setting, Stage)],
    shard: Shard,
    progress: &(dyn Fn() + Sync),
) -> Vec<(usize, Result<RunScore, String>)> {
    let n_cases = spec.cases.len();
    let jobs: Vec<usize> = (0..settings.len() * n_cases)
        .filter(|&k| shard.takes(k))
        .collect();
    pool.install(|| {
        jobs.par_iter()
            .map(|&k| {
                let r = fly(
                    spec,
                    base,
                    &settings[k / n_cases].0,
                    &spec.cases[k % n_cases],
                );
                progress();
                (k, r)
            })
            .collect()
    })
}

fn strip(runs: Vec<(usize, Result<RunScore, String>)>) -> Vec<Result<RunScore, String>> {
    runs.into_iter().map(|(_, r)| r).collect()
}

/// Every setting's score from its stage's flights (all of them, in index order).
fn scores(
    spec: &SweepSpec,
    settings: &[(Setting, Stage)],
    runs: Vec<Result<RunScore, String>>,
) -> Vec<SettingScore> {
    let truth = spec.true_masses_kg();
    let mut it = runs.into_iter();
    settings
        .iter()
        .map(|&(setting, stage)| {
            let runs: Vec<_> = it.by_ref().take(spec.cases.len()).collect();
            SettingScore::new(setting, stage, runs, &truth)
        })
        .collect()
}

fn report(
    spec: SweepSpec,
    stage1: Vec<SettingScore>,
    stage2: Vec<SettingScore>,
    wall_s: f64,
    threads: usize,
) -> Report {
    let mut ranked: Vec<SettingScore> = stage1.iter().chain(stage2.iter()).cloned().collect();
    ranked.sort_by(better);
    let runs = ranked.len() * spec.cases.len();
    Report {
        spec,
        ranked,
        stage1,
        runs,
        wall_s,
        threads,
    }
}

#[cfg(test)]
mod tests;
