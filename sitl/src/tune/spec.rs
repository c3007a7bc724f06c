//! What a sweep is made of: the setting flown ([`Setting`], the `[position]` values of the
//! mass projection of eq. 27 and the robust term of eq. 30), where the grids are centred
//! ([`Centre`]), the payload cases ([`Case`]), the grids ([`Grid`]), what flies the cases
//! ([`Backend`]) and the two stages' settings they expand to ([`SweepSpec`]).
//!
//! Every value is rounded here, before it is flown ([`round_to`], [`sig3`]), so the snippet
//! printed is exactly the setting that was scored (module docs of [`super`]).

use std::path::PathBuf;

use osprey::config::PositionConfig;
use serde::Serialize;

use super::TuneError;
use crate::fast::Scenario;

/// The paper's experimental mass bounds (Sec. IV-B), kg.
pub const PAPER_BOUNDS_KG: (f64, f64) = (0.8, 1.8);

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

    pub(super) fn validate(&self) -> Result<(), TuneError> {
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
