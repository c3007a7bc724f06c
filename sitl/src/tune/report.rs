//! A finished sweep's ranking: every setting's score over the cases ([`SettingScore`]: the
//! mean and the worst J), the ranking order (cost, then narrower bounds: they bound the
//! parameter drift of eq. 27 more tightly at no measured cost), and the [`Report`] with its
//! CSV and heatmap.

use serde::Serialize;

use super::{RunScore, Setting, SweepSpec, heatmap};

/// Which stage produced a setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Bounds,
    Paper,
    Gains,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Bounds => "bounds",
            Stage::Paper => "paper",
            Stage::Gains => "gains",
        }
    }
}

/// A setting and what it scored on every case.
#[derive(Debug, Clone)]
pub struct SettingScore {
    pub setting: Setting,
    pub stage: Stage,
    /// One per case, in the spec's order; `Err` = the flight could not be set up.
    pub runs: Vec<Result<RunScore, String>>,
    pub cost: f64,
    pub cost_worst: f64,
    /// The bounds contain every true mass of every case.
    pub contains_truth: bool,
}

impl SettingScore {
    pub(super) fn new(
        setting: Setting,
        stage: Stage,
        runs: Vec<Result<RunScore, String>>,
        truth: &[f64],
    ) -> Self {
        let costs: Vec<f64> = runs
            .iter()
            .map(|r| r.as_ref().map_or(f64::INFINITY, |s| s.cost))
            .collect();
        let cost = if costs.is_empty() {
            f64::INFINITY
        } else {
            costs.iter().sum::<f64>() / costs.len() as f64
        };
        Self {
            setting,
            stage,
            cost,
            cost_worst: costs.iter().copied().fold(0.0, f64::max),
            contains_truth: truth.iter().all(|&m| setting.contains(m)),
            runs,
        }
    }
}

/// The ranking order: cost, then narrower bounds (module docs).
pub(super) fn better(a: &SettingScore, b: &SettingScore) -> std::cmp::Ordering {
    a.cost
        .total_cmp(&b.cost)
        .then(a.setting.width_kg().total_cmp(&b.setting.width_kg()))
}

/// A finished sweep.
#[derive(Debug, Clone)]
pub struct Report {
    pub spec: SweepSpec,
    /// Ranked best first.
    pub ranked: Vec<SettingScore>,
    /// Stage 1 in grid order (the heatmap's cells), the paper's setting last.
    pub stage1: Vec<SettingScore>,
    pub runs: usize,
    pub wall_s: f64,
    pub threads: usize,
}

impl Report {
    pub fn recommended(&self) -> &SettingScore {
        &self.ranked[0]
    }

    /// The paper's bounds at the centre gains.
    pub fn paper(&self) -> Option<&SettingScore> {
        self.stage1.iter().find(|s| s.stage == Stage::Paper)
    }

    /// The recommended bounds at the centre gains (isolates what the bounds alone do).
    pub fn recommended_bounds_at_centre(&self) -> Option<&SettingScore> {
        let r = self.recommended().setting;
        self.stage1.iter().find(|s| {
            s.stage == Stage::Bounds
                && s.setting.mass_min_kg == r.mass_min_kg
                && s.setting.mass_max_kg == r.mass_max_kg
        })
    }

    /// The CSV: one row per setting, ranked, with each case's figures.
    pub fn csv(&self) -> String {
        let mut out = String::from(
            "rank,stage,mass_min_kg,mass_max_kg,rho_m,robust_d_m_s2,robust_eps_m_s,cost,cost_worst,contains_truth",
        );
        for c in &self.spec.cases {
            let n = &c.name;
            out.push_str(&format!(
                ",{n}.cost,{n}.pos_rms_m,{n}.pos_rms_pickdrop_m,{n}.pinned_frac,{n}.mass_final_kg,{n}.failsafes,{n}.crashed,{n}.error"
            ));
        }
        out.push('\n');
        for (i, s) in self.ranked.iter().enumerate() {
            let p = &s.setting;
            out.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}",
                i + 1,
                s.stage.name(),
                p.mass_min_kg,
                p.mass_max_kg,
                p.rho_m,
                p.robust_d_m_s2,
                p.robust_eps_m_s,
                num(s.cost),
                num(s.cost_worst),
                s.contains_truth
            ));
            for r in &s.runs {
                match r {
                    Ok(r) => out.push_str(&format!(
                        ",{},{},{},{},{},{},{},",
                        num(r.cost),
                        num(r.pos_rms_m),
                        r.pos_rms_pickdrop_m.map(num).unwrap_or_default(),
                        num(r.pinned_frac),
                        r.mass_final_kg.map(num).unwrap_or_default(),
                        r.failsafes.join(" "),
                        r.crashed
                    )),
                    Err(e) => out.push_str(&format!(",inf,,,,,,,{}", csv_text(e))),
                }
            }
            out.push('\n');
        }
        out
    }

    /// The stage-1 heatmap (m_min × m_max) as a self-contained SVG.
    pub fn heatmap_svg(&self) -> String {
        heatmap::svg(self)
    }
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.6}")
    } else {
        "inf".into()
    }
}

fn csv_text(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "'").replace('\n', " "))
}
