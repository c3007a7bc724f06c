//! A sweep in shards (`osprey tune --shard I/N`, `osprey tune merge`; module docs of
//! [`super`]): the part file one shard writes ([`TunePart`]), the plan fingerprint that keeps
//! parts of different sweeps apart ([`plan_id`]), flying one shard of a stage
//! ([`sweep_part`]) and merging a stage's shards ([`merge_parts`]) into the whole stage 1 or
//! the report the unsharded [`super::sweep`] gives.

use std::time::Instant;

use osprey::config::Config;
use serde::Serialize;

use super::{
    Report, RunScore, Setting, SweepSpec, TuneError, best_bounds, fly_part, report, scores,
    stage1_settings, stage2_settings, strip, worker_pool,
};

pub use crate::suite::Shard;

/// One shard's flights of one stage (`tune-part.json`), or a merged stage 1
/// (`tune-stage1.json`, shard 1/1).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct TunePart {
    /// Format of this file (1).
    pub format: u32,
    /// [`plan_id`] of the sweep.
    pub plan: String,
    /// 1 (the bounds grid) or 2 (the gains at stage 1's best bounds).
    pub stage: u8,
    pub shard: Shard,
    /// Flights in the whole stage.
    pub planned: usize,
    /// This shard's flights: (index in the stage, what it scored).
    pub runs: Vec<(usize, Result<RunScore, String>)>,
    /// Stage 2: the whole stage 1 it was planned from, in index order.
    #[serde(default)]
    pub stage1: Vec<Result<RunScore, String>>,
    /// Wall time of this part's flights, s (not in the CSV).
    pub wall_s: f64,
}

/// The file a shard writes in its --out-dir, and the merged stage 1's.
pub const PART_FILE: &str = "tune-part.json";
pub const STAGE1_FILE: &str = "tune-stage1.json";

/// A fingerprint of what decides a sweep's flights: the centre, the cases, the grid, the
/// vehicle, what flies them (not where its logs go), the base config and this build.
pub fn plan_id(spec: &SweepSpec, base: &Config) -> String {
    let text = format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{}|{base:?}",
        osprey::VERSION,
        spec.centre,
        spec.cases.iter().map(|c| &c.scenario).collect::<Vec<_>>(),
        spec.grid,
        spec.quad_mass_kg,
        spec.backend.describe()
    );
    let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    format!("{h:016x}")
}

/// Fly one shard of a stage: stage 1 without `stage1`, else stage 2 planned from that whole
/// merged stage 1 (its flights in index order).
pub fn sweep_part(
    spec: &SweepSpec,
    base: &Config,
    threads: Option<usize>,
    shard: Shard,
    stage1: Option<Vec<Result<RunScore, String>>>,
    progress: &(dyn Fn() + Sync),
) -> Result<TunePart, TuneError> {
    spec.validate()?;
    let started = Instant::now();
    let pool = worker_pool(threads)?;
    let s1 = stage1_settings(spec);
    let (stage, settings, stage1) = match stage1 {
        None => (1, s1, Vec::new()),
        Some(runs) => {
            if runs.len() != s1.len() * spec.cases.len() {
                return Err(TuneError::Spec(format!(
                    "the merged stage 1 holds {} flights, this sweep's stage 1 has {}",
                    runs.len(),
                    s1.len() * spec.cases.len()
                )));
            }
            let scored = scores(spec, &s1, runs.clone());
            (2, stage2_settings(spec, &scored)?, runs)
        }
    };
    let runs = fly_part(spec, base, &pool, &settings, shard, progress);
    Ok(TunePart {
        format: 1,
        plan: plan_id(spec, base),
        stage,
        shard,
        planned: settings.len() * spec.cases.len(),
        runs,
        stage1,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// What a merge of parts gives.
#[derive(Debug)]
pub enum Merged {
    /// The whole stage 1 (write it as [`STAGE1_FILE`], then fly stage 2's shards from it).
    Stage1 {
        part: TunePart,
        /// Stage 1's best bounds, which stage 2 sweeps the gains at.
        best_bounds: Setting,
    },
    /// The whole sweep.
    Report(Box<Report>),
}

/// Merge every shard of one stage of `spec`'s sweep (checked: one plan, each shard once,
/// each complete, stage 2's all planned from the same stage 1).
pub fn merge_parts(
    spec: &SweepSpec,
    base: &Config,
    parts: &[(String, TunePart)],
) -> Result<Merged, TuneError> {
    let bad = |m: String| Err(TuneError::Spec(m));
    let plan = plan_id(spec, base);
    let Some((first_path, first)) = parts.first() else {
        return bad("nothing to merge: name the shards' --out-dir directories".into());
    };
    for (path, p) in parts {
        if p.plan != plan {
            return bad(format!(
                "{path} is of plan {}, these options give plan {plan}: merge with the options \
                 the shards flew with (and the same build)",
                p.plan
            ));
        }
        if p.stage != first.stage {
            return bad(format!(
                "{path} is stage {}, {first_path} stage {}: merge one stage at a time",
                p.stage, first.stage
            ));
        }
        if p.stage == 2 && p.stage1 != first.stage1 {
            return bad(format!(
                "{path} and {first_path} were planned from different stage-1 results"
            ));
        }
    }
    let headers: Vec<crate::suite::PartHeader> = parts
        .iter()
        .map(|(path, p)| crate::suite::PartHeader {
            path: path.clone(),
            plan: p.plan.clone(),
            planned: p.planned,
            shard: p.shard,
            held: p.runs.len(),
        })
        .collect();
    crate::suite::check_parts(&headers).map_err(|e| TuneError::Spec(e.to_string()))?;
    let mut runs: Vec<(usize, Result<RunScore, String>)> = parts
        .iter()
        .flat_map(|(_, p)| p.runs.iter().cloned())
        .collect();
    runs.sort_by_key(|(k, _)| *k);
    let wall_s: f64 = parts.iter().map(|(_, p)| p.wall_s).sum();
    let s1 = stage1_settings(spec);
    if first.stage == 1 {
        let best_bounds = best_bounds(&scores(spec, &s1, strip(runs.clone())))?;
        return Ok(Merged::Stage1 {
            part: TunePart {
                format: 1,
                plan,
                stage: 1,
                shard: Shard::WHOLE,
                planned: first.planned,
                runs,
                stage1: Vec::new(),
                wall_s,
            },
            best_bounds,
        });
    }
    let stage1 = scores(spec, &s1, first.stage1.clone());
    let s2 = stage2_settings(spec, &stage1)?;
    let stage2 = scores(spec, &s2, strip(runs));
    Ok(Merged::Report(Box::new(report(
        spec.clone(),
        stage1,
        stage2,
        wall_s,
        parts.len(),
    ))))
}
