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

pub mod heatmap;
pub mod identify;

use std::path::PathBuf;
use std::time::Instant;

use osprey::config::{Config, PositionConfig};
use osprey::control::registry;
use rayon::prelude::*;
use serde::Serialize;

use crate::fast::{self, Flight, GainSet, RunOptions, Scenario};

/// Weight of the pinned fraction (1.0 = pinned the whole flight costs as much as 10 cm RMS).
pub const W_PIN: f64 = 10.0;
/// Cost of each failsafe raised.
pub const W_FAILSAFE: f64 = 5.0;
/// Cost of a crash.
pub const W_CRASH: f64 = 50.0;
/// The paper's experimental mass bounds (Sec. IV-B), kg.
pub const PAPER_BOUNDS_KG: (f64, f64) = (0.8, 1.8);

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

/// One point of the sweep: what goes into `[position]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Setting {
    pub mass_min_kg: f64,
    pub mass_max_kg: f64,
    pub rho_m: f64,
    pub robust_d_m_s2: f64,
    pub robust_eps_m_s: f64,
}

impl Setting {
    /// `base` with this setting; m̂(0) is the centre mass, clamped into the bounds.
    pub fn apply(&self, base: &PositionConfig, initial_kg: f64) -> PositionConfig {
        PositionConfig {
            mass_min_kg: self.mass_min_kg,
            mass_max_kg: self.mass_max_kg,
            mass_initial_kg: initial_kg.clamp(self.mass_min_kg, self.mass_max_kg),
            rho_m: self.rho_m,
            robust_d_m_s2: self.robust_d_m_s2,
            robust_eps_m_s: self.robust_eps_m_s,
            ..base.clone()
        }
    }

    pub fn contains(&self, m_kg: f64) -> bool {
        (self.mass_min_kg..=self.mass_max_kg).contains(&m_kg)
    }

    pub fn width_kg(&self) -> f64 {
        self.mass_max_kg - self.mass_min_kg
    }

    /// A config fragment ready to paste into the vehicle config.
    pub fn snippet(&self, initial_kg: f64) -> String {
        format!(
            "[position]\nmass_min_kg = {}\nmass_max_kg = {}\nmass_initial_kg = {}\nrho_m = {}\nrobust_d_m_s2 = {}\nrobust_eps_m_s = {}\n",
            self.mass_min_kg,
            self.mass_max_kg,
            round_to(initial_kg.clamp(self.mass_min_kg, self.mass_max_kg), 0.01),
            self.rho_m,
            self.robust_d_m_s2,
            self.robust_eps_m_s
        )
    }
}

/// Where the sweep is centred: the empty vehicle's total mass (what m̂ should find without a
/// payload) and the gains the grids are factors of.
#[derive(Debug, Clone, PartialEq)]
pub struct Centre {
    pub mass_kg: f64,
    pub rho_m: f64,
    pub robust_d_m_s2: f64,
    pub robust_eps_m_s: f64,
    /// Where the centre came from, for the output.
    pub source: String,
}

impl Centre {
    /// The centre for a config's gains and a vehicle mass.
    pub fn new(mass_kg: f64, position: &PositionConfig, source: impl Into<String>) -> Self {
        Self {
            mass_kg,
            rho_m: position.rho_m,
            robust_d_m_s2: position.robust_d_m_s2,
            robust_eps_m_s: position.robust_eps_m_s,
            source: source.into(),
        }
    }
}

/// What the vehicle flies through in one case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Figure {
    /// The paper's lemniscate with the paper's arm ramp out and back.
    Lemniscate,
    /// Hover with a quick arm reach forward, held while the payload is carried, then back.
    HoverReach,
}

/// One payload case: a scenario generated from a figure, a payload and a seed.
#[derive(Debug, Clone)]
pub struct Case {
    pub name: String,
    pub payload_kg: f64,
    pub scenario: Scenario,
}

impl Case {
    /// A case of `duration_s` (the payload is picked at 36 % and dropped at 71 % of it: 25 s
    /// and 50 s of a 70 s flight; no payload = the arm motion only).
    pub fn new(
        figure: Figure,
        payload_kg: f64,
        seed: u64,
        duration_s: f64,
    ) -> Result<Self, TuneError> {
        let d = duration_s;
        // A pick at 36 % must come after the 5 s take-off; a lemniscate needs its 3 s ramps
        // up and down and the 2 s rest at the end after the take-off.
        let shortest = match (payload_kg > 0.0, figure) {
            (true, _) => 20.0,
            (false, Figure::Lemniscate) => 13.0,
            (false, Figure::HoverReach) => 10.0,
        };
        if !(d.is_finite() && (shortest..=3600.0).contains(&d)) {
            return Err(TuneError::Spec(format!(
                "case duration {d} s: needs [{shortest}, 3600] s (a pick at 36 % must come after \
                 the 5 s take-off; a lemniscate needs 5 s take-off + 2 × 3 s ramp + 2 s rest)"
            )));
        }
        let pick = round_to(0.36 * d, 0.1);
        let drop = round_to(0.71 * d, 0.1);
        let (tag, figure_toml, knots) = match figure {
            Figure::Lemniscate => (
                "lemniscate",
                "kind = \"lemniscate\"\nhalf_x_m = 1.0\nhalf_y_m = 0.5\nperiod_s = 14.0\nramp_s = 3.0",
                format!(
                    "[[0.0, 4.71, 0.0], [{}, 5.3225, 0.6125], [{d}, 4.71, 0.0]]",
                    d / 2.0
                ),
            ),
            Figure::HoverReach => (
                "hover-reach",
                "kind = \"hover\"",
                format!(
                    "[[0.0, 4.71, 0.0], [{}, 5.3, 0.5], [{drop}, 5.3, 0.5], [{}, 4.71, 0.0]]",
                    round_to(pick - 3.0, 0.1).max(5.0),
                    round_to((drop + 5.0).min(d), 0.1)
                ),
            ),
        };
        let name = format!("{tag}-{payload_kg:.2}kg-s{seed}");
        let payload = if payload_kg > 0.0 {
            format!(
                "[[payload]]\nt_s = {pick}\naction = \"pick\"\nmass_kg = {payload_kg}\n\n[[payload]]\nt_s = {drop}\naction = \"drop\"\n"
            )
        } else {
            String::new()
        };
        let text = format!(
            "name = \"{name}\"\ndescription = \"osprey tune case\"\nduration_s = {d}\nseed = {seed}\n\n[takeoff]\nheight_m = 1.0\nduration_s = 5.0\n\n[figure]\n{figure_toml}\n\n[arm]\nknots = {knots}\n\n{payload}"
        );
        let scenario =
            Scenario::from_toml_str(&name, &text).map_err(|source| TuneError::Scenario {
                case: name.clone(),
                source,
            })?;
        Ok(Self {
            name,
            payload_kg,
            scenario,
        })
    }

    /// Every true total mass the case flies with (empty, and with its payload).
    pub fn true_masses_kg(&self, empty_kg: f64) -> Vec<f64> {
        if self.payload_kg > 0.0 {
            vec![empty_kg, empty_kg + self.payload_kg]
        } else {
            vec![empty_kg]
        }
    }
}

/// The grids, as factors of the centre.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// m_min = factor × centre mass.
    pub m_min: Vec<f64>,
    /// m_max = factor × (centre mass + heaviest payload).
    pub m_max: Vec<f64>,
    pub rho_m: Vec<f64>,
    pub robust_d: Vec<f64>,
    pub robust_eps: Vec<f64>,
}

/// What flies every case (module docs).
#[derive(Debug, Clone, Default)]
pub enum Backend {
    /// The fast SITL with its emulated inner loop ([`crate::fast`]).
    #[default]
    Fast,
    /// The wire SITL against an autopilot over MAVLink ([`crate::wire`]).
    Wire(WireBackend),
}

/// The wire SITL's autopilot for a sweep.
#[derive(Debug, Clone)]
pub struct WireBackend {
    /// The emulator's personality (ignored when `firmware` is set).
    pub personality: Option<crate::fc::Personality>,
    /// Real firmware instead of the emulator.
    pub firmware: Option<crate::firmware::FirmwareSpec>,
    /// Where every flight's log and the firmware's run directories go.
    pub log_dir: PathBuf,
}

impl Backend {
    /// What the sweep flew on, for the summary and the CSV.
    pub fn describe(&self) -> String {
        match self {
            Self::Fast => "the fast SITL (emulated inner loop)".into(),
            Self::Wire(WireBackend {
                firmware: Some(fw), ..
            }) => format!("{} firmware, wire SITL (lockstep)", fw.name()),
            Self::Wire(WireBackend { personality, .. }) => format!(
                "the emulated {} autopilot, wire SITL (lockstep)",
                match personality {
                    Some(crate::fc::Personality::Ardupilot) => "ArduPilot",
                    _ => "PX4",
                }
            ),
        }
    }
}

/// Everything a sweep needs.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    pub centre: Centre,
    pub cases: Vec<Case>,
    pub grid: Grid,
    /// The simulated vehicle's frame mass, so that its total (frame + arm) is the centre
    /// mass; `None` = the vehicle file's.
    pub quad_mass_kg: Option<f64>,
    /// What flies the cases.
    pub backend: Backend,
}

impl SweepSpec {
    /// The default sweep: 4 cases of `duration_s` (lemniscate with the arm ramp and 0, 0.25,
    /// 0.5 kg; hover with an arm reach and 0.5 kg; seeds 1–4), a 5 × 5 bounds grid plus the
    /// paper's bounds, then 3 × 3 × 3 − 1 gain settings: 52 settings, 208 flights.
    pub fn default_sweep(
        centre: Centre,
        quad_mass_kg: Option<f64>,
        duration_s: f64,
    ) -> Result<Self, TuneError> {
        let cases = vec![
            Case::new(Figure::Lemniscate, 0.0, 1, duration_s)?,
            Case::new(Figure::Lemniscate, 0.25, 2, duration_s)?,
            Case::new(Figure::Lemniscate, 0.5, 3, duration_s)?,
            Case::new(Figure::HoverReach, 0.5, 4, duration_s)?,
        ];
        Ok(Self {
            centre,
            cases,
            grid: Grid {
                m_min: vec![0.5, 0.65, 0.8, 0.9, 1.0],
                m_max: vec![0.95, 1.0, 1.1, 1.25, 1.5],
                rho_m: vec![0.5, 1.0, 2.0],
                robust_d: vec![0.5, 1.0, 2.0],
                robust_eps: vec![0.5, 1.0, 2.0],
            },
            quad_mass_kg,
            backend: Backend::Fast,
        })
    }

    /// A reduced sweep for CI: 2 cases (lemniscate without payload, hover-reach with
    /// 0.5 kg), a 2 × 3 bounds grid plus the paper's, and ρm halved as the one gain variation:
    /// 8 settings, 16 flights.
    pub fn quick(
        centre: Centre,
        quad_mass_kg: Option<f64>,
        duration_s: f64,
    ) -> Result<Self, TuneError> {
        Ok(Self {
            centre,
            cases: vec![
                Case::new(Figure::Lemniscate, 0.0, 1, duration_s)?,
                Case::new(Figure::HoverReach, 0.5, 4, duration_s)?,
            ],
            grid: Grid {
                m_min: vec![0.65, 0.9],
                m_max: vec![0.95, 1.1, 1.5],
                rho_m: vec![0.5, 1.0],
                robust_d: vec![1.0],
                robust_eps: vec![1.0],
            },
            quad_mass_kg,
            backend: Backend::Fast,
        })
    }

    pub fn max_payload_kg(&self) -> f64 {
        self.cases.iter().map(|c| c.payload_kg).fold(0.0, f64::max)
    }

    /// Every true total mass of every case, ascending, deduplicated.
    pub fn true_masses_kg(&self) -> Vec<f64> {
        let mut m: Vec<f64> = self
            .cases
            .iter()
            .flat_map(|c| c.true_masses_kg(self.centre.mass_kg))
            .collect();
        m.sort_by(f64::total_cmp);
        m.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        m
    }

    /// Stage 1's settings: the bounds grid (row-major, m_min outer), then the paper's bounds.
    pub fn stage1(&self) -> Vec<Setting> {
        let c = &self.centre;
        let top = c.mass_kg + self.max_payload_kg();
        let mut out = Vec::new();
        for &fmin in &self.grid.m_min {
            for &fmax in &self.grid.m_max {
                let lo = round_to(fmin * c.mass_kg, 0.01);
                let hi = round_to(fmax * top, 0.01);
                if lo < hi {
                    out.push(self.at_centre_gains(lo, hi));
                }
            }
        }
        out.push(self.paper());
        out
    }

    /// The paper's bounds at the centre gains.
    pub fn paper(&self) -> Setting {
        self.at_centre_gains(PAPER_BOUNDS_KG.0, PAPER_BOUNDS_KG.1)
    }

    fn at_centre_gains(&self, lo: f64, hi: f64) -> Setting {
        let c = &self.centre;
        Setting {
            mass_min_kg: lo,
            mass_max_kg: hi,
            rho_m: sig3(c.rho_m),
            robust_d_m_s2: sig3(c.robust_d_m_s2),
            robust_eps_m_s: sig3(c.robust_eps_m_s),
        }
    }

    /// Stage 2's settings: the gain grid at `bounds`, without the centre point (stage 1 flew it).
    pub fn stage2(&self, bounds: &Setting) -> Vec<Setting> {
        let c = &self.centre;
        let g = &self.grid;
        let mut out = Vec::new();
        for &fr in &g.rho_m {
            for &fd in &g.robust_d {
                for &fe in &g.robust_eps {
                    let s = Setting {
                        rho_m: sig3(fr * c.rho_m),
                        robust_d_m_s2: sig3(fd * c.robust_d_m_s2),
                        robust_eps_m_s: sig3(fe * c.robust_eps_m_s),
                        ..*bounds
                    };
                    if s != *bounds {
                        out.push(s);
                    }
                }
            }
        }
        out
    }

    /// Flights in the whole sweep (known before it starts, for a progress bar).
    pub fn total_runs(&self) -> usize {
        let n1 = self.stage1().len();
        let n2 = self.grid.rho_m.len() * self.grid.robust_d.len() * self.grid.robust_eps.len();
        let centre_in_grid = self.grid.rho_m.contains(&1.0)
            && self.grid.robust_d.contains(&1.0)
            && self.grid.robust_eps.contains(&1.0);
        (n1 + n2 - usize::from(centre_in_grid)) * self.cases.len()
    }

    fn validate(&self) -> Result<(), TuneError> {
        let c = &self.centre;
        let ok = |x: f64| x.is_finite() && x > 0.0;
        let d_ok = c.robust_d_m_s2.is_finite() && c.robust_d_m_s2 >= 0.0;
        if !(ok(c.mass_kg) && ok(c.rho_m) && ok(c.robust_eps_m_s) && d_ok) {
            return Err(TuneError::Spec(format!(
                "centre mass {} kg, ρm {}, d {}, ε {}: each must be finite and > 0 (d ≥ 0)",
                c.mass_kg, c.rho_m, c.robust_d_m_s2, c.robust_eps_m_s
            )));
        }
        if self.cases.is_empty() {
            return Err(TuneError::Spec("no cases".into()));
        }
        let g = &self.grid;
        for (name, v) in [
            ("m_min", &g.m_min),
            ("m_max", &g.m_max),
            ("rho_m", &g.rho_m),
            ("robust_d", &g.robust_d),
            ("robust_eps", &g.robust_eps),
        ] {
            if v.is_empty() || !v.iter().all(|&f| ok(f)) {
                return Err(TuneError::Spec(format!(
                    "grid {name}: needs factors, each finite and > 0"
                )));
            }
        }
        Ok(())
    }
}

/// What one flight scored.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunScore {
    pub pos_rms_m: f64,
    pub pos_rms_pickdrop_m: Option<f64>,
    pub pinned_frac: f64,
    pub failsafes: Vec<String>,
    pub crashed: bool,
    pub mass_final_kg: Option<f64>,
    pub cost: f64,
}

/// J of one flight (module docs).
pub fn run_cost(
    pos_rms_m: f64,
    pickdrop_rms_m: Option<f64>,
    pinned_frac: f64,
    failsafes: usize,
    crashed: bool,
) -> f64 {
    let j = 100.0 * pickdrop_rms_m.unwrap_or(0.0)
        + 100.0 * pos_rms_m
        + W_PIN * pinned_frac
        + W_FAILSAFE * failsafes as f64
        + if crashed { W_CRASH } else { 0.0 };
    if j.is_finite() { j } else { f64::INFINITY }
}

/// Fraction of the trace after `from_s` with m̂ within `tol_kg` of a bound.
pub fn pinned_fraction(flight: &Flight, from_s: f64, lo: f64, hi: f64, tol_kg: f64) -> f64 {
    pinned_fraction_of(
        flight.trace.iter().map(|s| (s.t_s, s.mass_est_kg)),
        from_s,
        lo,
        hi,
        tol_kg,
    )
}

/// [`pinned_fraction`] of any (t, m̂) series.
pub fn pinned_fraction_of(
    samples: impl Iterator<Item = (f64, Option<f64>)>,
    from_s: f64,
    lo: f64,
    hi: f64,
    tol_kg: f64,
) -> f64 {
    let (mut n, mut pinned) = (0u64, 0u64);
    for (_, m) in samples.filter(|(t, _)| *t >= from_s) {
        if let Some(m) = m {
            n += 1;
            if m - lo <= tol_kg || hi - m <= tol_kg {
                pinned += 1;
            }
        }
    }
    if n == 0 {
        0.0
    } else {
        pinned as f64 / n as f64
    }
}

/// Score a finished flight of `setting`.
pub fn score_flight(flight: &Flight, case: &Case, setting: &Setting, cfg: &Config) -> RunScore {
    let pinned = pinned_fraction(
        flight,
        case.scenario.score_from_s(),
        setting.mass_min_kg,
        setting.mass_max_kg,
        cfg.guards.mass_pinned_tol_kg,
    );
    score_card(
        &flight.card,
        pinned,
        flight.trace.last().and_then(|s| s.mass_est_kg),
    )
}

/// Score a wire flight of `setting`: the pinned fraction and the final m̂ over the
/// companion's own trace while its mission flew (its scenario time starts at take-off,
/// `flying_from_s`; the landing after the scenario is not scored: on the ground m̂ drifts
/// to a bound, which is no fault of the bounds).
pub fn score_wire_flight(
    flight: &crate::wire::WireFlight,
    case: &Case,
    setting: &Setting,
    cfg: &Config,
) -> RunScore {
    let trace: Vec<_> = flight.report.trace.iter().filter(|r| r.flying).collect();
    let from = flight.report.flying_from_s.unwrap_or(0.0) + case.scenario.score_from_s();
    let pinned = pinned_fraction_of(
        trace.iter().map(|r| (r.t_s, r.mass_est_kg)),
        from,
        setting.mass_min_kg,
        setting.mass_max_kg,
        cfg.guards.mass_pinned_tol_kg,
    );
    score_card(
        &flight.card,
        pinned,
        trace.iter().rev().find_map(|r| r.mass_est_kg),
    )
}

/// A flight's [`RunScore`] from its scorecard and pinned fraction.
fn score_card(
    card: &osprey::scorecard::Scorecard,
    pinned: f64,
    mass_final_kg: Option<f64>,
) -> RunScore {
    let failsafes: Vec<String> = card
        .failsafes
        .iter()
        .filter(|f| f.as_str() != "mass_pinned")
        .cloned()
        .collect();
    RunScore {
        pos_rms_m: card.pos_rms_m,
        pos_rms_pickdrop_m: card.pos_rms_pickdrop_m,
        pinned_frac: pinned,
        cost: run_cost(
            card.pos_rms_m,
            card.pos_rms_pickdrop_m,
            pinned,
            failsafes.len(),
            card.crashed,
        ),
        failsafes,
        crashed: card.crashed,
        mass_final_kg,
    }
}

/// Fly `setting` on `case`.
pub fn fly(
    spec: &SweepSpec,
    base: &Config,
    setting: &Setting,
    case: &Case,
) -> Result<RunScore, String> {
    let mut cfg = base.clone();
    cfg.position = setting.apply(&base.position, spec.centre.mass_kg);
    if let Backend::Wire(w) = &spec.backend {
        let opts = crate::wire::WireOptions {
            personality: w.personality,
            firmware: w.firmware.clone(),
            log_dir: w.log_dir.clone(),
            quad_mass_kg: spec.quad_mass_kg,
            ..crate::wire::WireOptions::default()
        };
        let flight = crate::wire::run(&case.scenario, &cfg, &opts).map_err(|e| e.to_string())?;
        return Ok(score_wire_flight(&flight, case, setting, &cfg));
    }
    let cfg = fast::companion_config(&case.scenario, &cfg, GainSet::Default)
        .map_err(|e| e.to_string())?;
    let opts = RunOptions {
        quad_mass_kg: spec.quad_mass_kg,
        ..RunOptions::default()
    };
    let flight = fast::run_named(&case.scenario, &cfg, registry::PRIMARY, &opts)
        .map_err(|e| e.to_string())?;
    Ok(score_flight(&flight, case, setting, &cfg))
}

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
    fn new(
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
fn better(a: &SettingScore, b: &SettingScore) -> std::cmp::Ordering {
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

/// `x` rounded to a multiple of `step`.
pub fn round_to(x: f64, step: f64) -> f64 {
    let r = (x / step).round() * step;
    // Print 1.21, not 1.2100000000000002.
    (r * 1e6).round() / 1e6
}

/// `x` to three significant digits.
pub fn sig3(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let e = x.abs().log10().floor() as i32 - 2;
    let step = 10f64.powi(e);
    let r = (x / step).round() * step;
    format!("{r:.*}", (-e).max(0) as usize).parse().unwrap_or(r)
}

#[cfg(test)]
mod tests;
