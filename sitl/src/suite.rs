//! `osprey sitl --suite FILE|DIR --seeds A..B --jobs J [--fast]`: many scenarios × seeds,
//! in parallel, summarised per scenario and scorecard key (mean, p95, worst) with every
//! failed `[expect]` check listed, written as `suite.json` and `suite.csv`.
//!
//! A suite is a TOML file `scenarios = ["paper-lemniscate", "my-case.toml", …]` (built-in
//! names, or paths relative to the file), or a directory whose `*.toml` files are the
//! scenarios. The summary holds no wall-clock figure and is ordered by scenario, then seed,
//! so the same suite gives the same bytes whatever the job count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use osprey::expect::{self, Expectation, FlightVerdicts, Verdict};
use osprey::scorecard::Scorecard;
use serde::{Deserialize, Serialize};

use crate::fast::{Scenario, ScenarioError};

/// Why a suite could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("cannot read suite {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("suite {path}: {message}")]
    Invalid { path: String, message: String },
    #[error("suite {path}: {source}")]
    Scenario {
        path: String,
        #[source]
        source: ScenarioError,
    },
    #[error("--seeds {0:?}: expected A..B (inclusive, A ≤ B, at most 100000 seeds) or one seed")]
    Seeds(String),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteFile {
    scenarios: Vec<String>,
}

/// The scenarios of a suite file or directory, in the file's order (a directory's sorted by
/// file name).
pub fn load(path: &Path) -> Result<Vec<Scenario>, SuiteError> {
    let shown = path.display().to_string();
    let read_err = |source| SuiteError::Read {
        path: shown.clone(),
        source,
    };
    let scenario_err = |source| SuiteError::Scenario {
        path: shown.clone(),
        source,
    };
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(read_err)?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(SuiteError::Invalid {
                path: shown,
                message: "no .toml scenario in the directory".into(),
            });
        }
        return files
            .iter()
            .map(|f| Scenario::load(&f.display().to_string()).map_err(scenario_err))
            .collect();
    }
    let text = std::fs::read_to_string(path).map_err(read_err)?;
    let file: SuiteFile = toml::from_str(&text).map_err(|e| SuiteError::Invalid {
        path: shown.clone(),
        message: e.to_string(),
    })?;
    if file.scenarios.is_empty() {
        return Err(SuiteError::Invalid {
            path: shown,
            message: "scenarios = [] lists none".into(),
        });
    }
    let base = path.parent().unwrap_or(Path::new("."));
    file.scenarios
        .iter()
        .map(|s| {
            let builtin = crate::fast::scenario::BUILTIN.iter().any(|(n, _)| n == s);
            let name = if builtin {
                s.clone()
            } else {
                base.join(s).display().to_string()
            };
            Scenario::load(&name).map_err(scenario_err)
        })
        .collect()
}

/// `A..B` (inclusive) or a single seed.
pub fn parse_seeds(s: &str) -> Result<Vec<u64>, SuiteError> {
    let bad = || SuiteError::Seeds(s.to_string());
    let (a, b) = match s.split_once("..") {
        Some((a, b)) => (
            a.trim().parse::<u64>().map_err(|_| bad())?,
            b.trim().parse::<u64>().map_err(|_| bad())?,
        ),
        None => {
            let v = s.trim().parse::<u64>().map_err(|_| bad())?;
            (v, v)
        }
    };
    if a > b || b - a >= 100_000 {
        return Err(bad());
    }
    Ok((a..=b).collect())
}

/// One flight of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteFlight {
    pub scenario: String,
    pub seed: u64,
    pub card: Scorecard,
    /// The failed checks, as text (`FAIL …`).
    pub failed: Vec<String>,
}

/// mean / p95 / worst of one key over a scenario's seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    pub p95: f64,
    pub worst: f64,
}

/// The summary `suite.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteSummary {
    pub flights: usize,
    pub failed_flights: usize,
    /// scenario → key → statistics (numeric keys with a value, wall time left out).
    pub stats: BTreeMap<String, BTreeMap<String, Stat>>,
    /// Every failed check, `scenario seed N: FAIL …`, in scenario and seed order.
    pub failures: Vec<String>,
}

/// Keys summarised: the numeric scorecard keys that say how the flight went (not the
/// wall time, which differs run to run, nor the seed).
const STAT_KEYS: [&str; 14] = [
    "pos_rms_m",
    "pos_max_m",
    "pos_rms_pickdrop_m",
    "att_rms_rad",
    "pitch_arm_rms_rad",
    "ee_rms_m",
    "mass_final_rel_err",
    "mass_settle_s",
    "mass_step_settle_s",
    "touchdown_m_s",
    "mocap_age_p99_ms",
    "frames_dropped",
    "sim_s",
    "setpoints_tx",
];

/// Judge one flight with its scenario's checks and the extra ones.
pub fn judge(scenario: &Scenario, extra: &[Expectation], card: Scorecard) -> SuiteFlight {
    let verdicts = verdicts(scenario, extra, &card);
    SuiteFlight {
        scenario: card.scenario.clone(),
        seed: card.seed,
        failed: verdicts
            .iter()
            .filter(|v| !v.passed)
            .map(|v| v.to_string())
            .collect(),
        card,
    }
}

fn verdicts(scenario: &Scenario, extra: &[Expectation], card: &Scorecard) -> Vec<Verdict> {
    let mut checks = scenario.expectations();
    checks.extend(extra.iter().cloned());
    expect::check_all(&checks, card)
}

fn value(card: &Scorecard, key: &str) -> Option<f64> {
    card.number(key)
}

/// The summary of `flights` (any order: sorted here).
pub fn summarise(flights: &mut [SuiteFlight]) -> SuiteSummary {
    flights.sort_by(|a, b| (&a.scenario, a.seed).cmp(&(&b.scenario, b.seed)));
    let mut stats: BTreeMap<String, BTreeMap<String, Stat>> = BTreeMap::new();
    let mut scenarios: Vec<&str> = flights.iter().map(|f| f.scenario.as_str()).collect();
    scenarios.dedup();
    for sc in scenarios {
        let of: Vec<&SuiteFlight> = flights.iter().filter(|f| f.scenario == sc).collect();
        let mut per = BTreeMap::new();
        for key in STAT_KEYS {
            let mut v: Vec<f64> = of.iter().filter_map(|f| value(&f.card, key)).collect();
            if v.is_empty() {
                continue;
            }
            v.sort_by(f64::total_cmp);
            let n = v.len();
            let mean = v.iter().sum::<f64>() / n as f64;
            let p95 = osprey::scorecard::percentile(&v, 95.0).unwrap_or(mean);
            let worst = v[n - 1];
            per.insert(
                key.to_string(),
                Stat {
                    n,
                    mean,
                    p95,
                    worst,
                },
            );
        }
        stats.insert(sc.to_string(), per);
    }
    let failures = flights
        .iter()
        .flat_map(|f| {
            f.failed
                .iter()
                .map(move |x| format!("{} seed {}: {x}", f.scenario, f.seed))
        })
        .collect();
    SuiteSummary {
        flights: flights.len(),
        failed_flights: flights.iter().filter(|f| !f.failed.is_empty()).count(),
        stats,
        failures,
    }
}

/// `suite.csv`: one row per scenario × key.
pub fn csv(summary: &SuiteSummary) -> String {
    let mut o = String::from("scenario,key,n,mean,p95,worst\n");
    for (sc, per) in &summary.stats {
        for (k, s) in per {
            o.push_str(&format!(
                "{sc},{k},{},{:.6},{:.6},{:.6}\n",
                s.n, s.mean, s.p95, s.worst
            ));
        }
    }
    o
}

/// The table printed at the end.
pub fn table(summary: &SuiteSummary) -> String {
    let mut o = format!(
        "{:<22} {:<20} {:>6} {:>12} {:>12} {:>12}\n",
        "scenario", "key", "n", "mean", "p95", "worst"
    );
    for (sc, per) in &summary.stats {
        for (k, s) in per {
            o.push_str(&format!(
                "{sc:<22} {k:<20} {:>6} {:>12.4} {:>12.4} {:>12.4}\n",
                s.n, s.mean, s.p95, s.worst
            ));
        }
    }
    o.push_str(&format!(
        "{} flights, {} with a failed check\n",
        summary.flights, summary.failed_flights
    ));
    for f in &summary.failures {
        o.push_str(&format!("  {f}\n"));
    }
    o
}

/// JUnit XML of every flight's checks.
pub fn junit(scenarios: &[Scenario], extra: &[Expectation], flights: &[SuiteFlight]) -> String {
    let per: Vec<FlightVerdicts> = flights
        .iter()
        .filter_map(|f| {
            let s = scenarios.iter().find(|s| s.name == f.scenario)?;
            Some(FlightVerdicts {
                scenario: f.scenario.clone(),
                seed: f.seed,
                wall_s: f.card.wall_s,
                verdicts: verdicts(s, extra, &f.card),
            })
        })
        .collect();
    expect::junit_xml("osprey sitl --suite", &per)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn card(scenario: &str, seed: u64, rms: f64) -> Scorecard {
        let mut c: Scorecard = serde_json::from_str(
            r#"{"scenario":"s","controller":"adaptive","gains":"default","attitude":"px4",
            "mode":"fast","seed":1,"sim_s":10.0,"wall_s":0.1,"pos_rms_m":0.0,"pos_max_m":0.0,
            "pos_rms_pickdrop_m":null,"att_rms_rad":0.0,"pitch_arm_rms_rad":0.0,"ee_rms_m":0.0,
            "mass_final_rel_err":null,"mass_settle_s":null,"mass_step_settle_s":null,
            "latency_p50_us":null,"latency_p99_us":null,"frames_rx":0,"frames_dropped":0,
            "setpoints_tx":0,"failsafes":[],"crashed":false}"#,
        )
        .unwrap();
        c.scenario = scenario.into();
        c.seed = seed;
        c.pos_rms_m = rms;
        c.wall_s = rms * 1000.0;
        c
    }

    #[test]
    fn seeds_parse_inclusive_and_refuse_nonsense() {
        assert_eq!(parse_seeds("1..3").unwrap(), vec![1, 2, 3]);
        assert_eq!(parse_seeds("7").unwrap(), vec![7]);
        assert_eq!(parse_seeds("1..100").unwrap().len(), 100);
        for bad in ["3..1", "a..b", "1..", "", "0..100000"] {
            assert!(parse_seeds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_summary_is_ordered_and_the_same_whatever_the_order_flown() {
        let make = |order: &[(u64, f64)]| {
            let mut v: Vec<SuiteFlight> = order
                .iter()
                .map(|(s, r)| SuiteFlight {
                    scenario: "a".into(),
                    seed: *s,
                    card: card("a", *s, *r),
                    failed: if *r > 0.03 {
                        vec!["FAIL pos_rms_m<=0.03".into()]
                    } else {
                        vec![]
                    },
                })
                .collect();
            summarise(&mut v)
        };
        let x = make(&[(1, 0.01), (2, 0.02), (3, 0.05), (4, 0.03)]);
        let y = make(&[(3, 0.05), (1, 0.01), (4, 0.03), (2, 0.02)]);
        assert_eq!(
            serde_json::to_string(&x).unwrap(),
            serde_json::to_string(&y).unwrap()
        );
        let s = &x.stats["a"]["pos_rms_m"];
        assert_eq!(s.n, 4);
        assert!((s.mean - 0.0275).abs() < 1e-12);
        assert_eq!(s.worst, 0.05);
        assert_eq!(x.failed_flights, 1);
        assert_eq!(x.failures, ["a seed 3: FAIL pos_rms_m<=0.03"]);
        // No wall time in the summary: it differs run to run.
        assert!(!x.stats["a"].contains_key("wall_s"));
        assert!(csv(&x).contains("a,pos_rms_m,4,0.027500,"));
    }
}
