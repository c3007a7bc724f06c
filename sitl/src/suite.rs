//! `osprey sitl --suite FILE|DIR --seeds A..B --jobs J [--fast]`: many scenarios × seeds,
//! in parallel, summarised per scenario and scorecard key (mean, p95, worst) with every
//! failed `[expect]` check listed, written as `suite.json` and `suite.csv`.
//!
//! A suite is a TOML file `scenarios = ["paper-lemniscate", "my-case.toml", …]` (built-in
//! names, or paths relative to the file), or a directory whose `*.toml` files are the
//! scenarios. The summary holds no wall-clock figure and is ordered by scenario, then seed,
//! so the same suite gives the same bytes whatever the job count.
//!
//! # Sharding
//!
//! `--shard I/N` flies the suite's flights `k` (0-based, in scenario, then seed order) with
//! `k mod N = I − 1`: round-robin, so every shard gets a share of every scenario and the
//! shards take about equally long. Every run (sharded or not) also writes `flights.json`, a
//! [`ShardRecord`]: the flights with their scorecards and verdicts, which shard of which
//! plan they are. [`merge`] checks that the records are the N shards of one plan, each
//! once and complete, and summarises their flights with [`summarise`] — exactly what the
//! unsharded run summarises, so its `suite.json` is the same bytes.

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
    #[error("--shard {0:?}: expected I/N with 1 ≤ I ≤ N ≤ 10000")]
    Shard(String),
}

/// Why shard records could not be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("nothing to merge: name the shards' --log-dir directories")]
    Empty,
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a suite's flights.json: {message}")]
    Parse { path: String, message: String },
    #[error(
        "{path} is shard {index}/{count} of plan {plan}, {first} of plan {first_plan}: the shards come from different suites, seeds, checks, sweeps or builds"
    )]
    PlanMismatch {
        path: String,
        index: usize,
        count: usize,
        plan: String,
        first: String,
        first_plan: String,
    },
    #[error("{path} is one of {count} shards, {first} one of {first_count}")]
    CountMismatch {
        path: String,
        count: usize,
        first: String,
        first_count: usize,
    },
    #[error("shard {index}/{count} is given twice ({a} and {b})")]
    Duplicate {
        index: usize,
        count: usize,
        a: String,
        b: String,
    },
    #[error("shard {index}/{count} is missing: merge needs every shard of the plan")]
    Missing { index: usize, count: usize },
    #[error(
        "{path}: shard {index}/{count} holds {got} flights, the plan gives it {expected} (an interrupted run?)"
    )]
    Incomplete {
        path: String,
        index: usize,
        count: usize,
        got: usize,
        expected: usize,
    },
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

/// `I/N`: shard I (1-based) of N.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole suite (an unsharded run).
    pub const WHOLE: Shard = Shard { index: 1, count: 1 };

    pub fn parse(s: &str) -> Result<Self, SuiteError> {
        let bad = || SuiteError::Shard(s.to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index = i.trim().parse::<usize>().map_err(|_| bad())?;
        let count = n.trim().parse::<usize>().map_err(|_| bad())?;
        if index == 0 || index > count || count > 10_000 {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether the suite's `k`-th flight (0-based) is this shard's.
    pub fn takes(&self, k: usize) -> bool {
        k % self.count == self.index - 1
    }

    /// This shard's items of `all` (round-robin, order kept).
    pub fn pick<T: Clone>(&self, all: &[T]) -> Vec<T> {
        all.iter()
            .enumerate()
            .filter(|(k, _)| self.takes(*k))
            .map(|(_, x)| x.clone())
            .collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// One check's verdict as `flights.json` keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckRecord {
    /// `KEY OP VALUE`.
    pub check: String,
    pub actual: String,
    pub passed: bool,
}

/// One flight of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteFlight {
    pub scenario: String,
    pub seed: u64,
    pub card: Scorecard,
    /// The failed checks, as text (`FAIL …`).
    pub failed: Vec<String>,
    /// Every check judged, passed or not (the JUnit file's cases).
    #[serde(default)]
    pub checks: Vec<CheckRecord>,
    /// The scenario's `[randomize]` draws for this seed, by name (empty without a table).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub draws: BTreeMap<String, f64>,
}

/// `flights.json`: what one run (a shard, or the whole suite as shard 1/1) flew.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// Format of this file (1).
    pub format: u32,
    /// Fingerprint of the whole suite: [`plan_id`].
    pub plan: String,
    /// Flights in the whole suite.
    pub planned: usize,
    pub shard: Shard,
    /// This shard's flights, in scenario, seed order.
    pub flights: Vec<SuiteFlight>,
}

/// The file a run's `--log-dir` gets beside `suite.json`.
pub const FLIGHTS_FILE: &str = "flights.json";

/// A fingerprint of everything that decides what a suite flies and judges: how (mode,
/// controller, gains, autopilot, the config), every scenario as loaded, every seed, the
/// command line's checks, and this build's version. Shards that agree on it are parts of
/// one plan. FNV-1a 64 of that description: a check against mixing up runs, not a seal.
pub fn plan_id(how: &str, flights: &[(&Scenario, u64)], extra: &[Expectation]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |s: &str| {
        for b in s.bytes().chain(std::iter::once(0u8)) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    eat(osprey::VERSION);
    eat(how);
    for e in extra {
        eat(&e.to_string());
    }
    for (s, seed) in flights {
        eat(&format!("{s:?}"));
        eat(&seed.to_string());
    }
    format!("{h:016x}")
}

/// What [`check_parts`] needs of a part (a suite shard's `flights.json`, or a tune shard).
#[derive(Debug, Clone)]
pub struct PartHeader {
    pub path: String,
    pub plan: String,
    pub planned: usize,
    pub shard: Shard,
    /// Flights the part holds.
    pub held: usize,
}

/// Check that `parts` are the N shards of one plan, each once and complete.
pub fn check_parts(parts: &[PartHeader]) -> Result<(), MergeError> {
    let Some(first) = parts.first() else {
        return Err(MergeError::Empty);
    };
    let count = first.shard.count;
    let mut seen: Vec<Option<&str>> = vec![None; count];
    for p in parts {
        if p.shard.count != count {
            return Err(MergeError::CountMismatch {
                path: p.path.clone(),
                count: p.shard.count,
                first: first.path.clone(),
                first_count: count,
            });
        }
        if p.plan != first.plan || p.planned != first.planned {
            return Err(MergeError::PlanMismatch {
                path: p.path.clone(),
                index: p.shard.index,
                count,
                plan: p.plan.clone(),
                first: first.path.clone(),
                first_plan: first.plan.clone(),
            });
        }
        let i = p.shard.index;
        let slot = seen
            .get_mut(i.wrapping_sub(1))
            .ok_or_else(|| MergeError::Parse {
                path: p.path.clone(),
                message: format!("shard {i}/{count} is out of range"),
            })?;
        if let Some(a) = slot {
            return Err(MergeError::Duplicate {
                index: i,
                count,
                a: a.to_string(),
                b: p.path.clone(),
            });
        }
        *slot = Some(&p.path);
        let expected = (0..p.planned).filter(|&k| p.shard.takes(k)).count();
        if p.held != expected {
            return Err(MergeError::Incomplete {
                path: p.path.clone(),
                index: i,
                count,
                got: p.held,
                expected,
            });
        }
    }
    if let Some(missing) = seen.iter().position(Option::is_none) {
        return Err(MergeError::Missing {
            index: missing + 1,
            count,
        });
    }
    Ok(())
}

/// Combine the shard records into the whole suite's flights, after checking that they are
/// the N shards of one plan, each once and complete.
pub fn merge(records: &[(String, ShardRecord)]) -> Result<Vec<SuiteFlight>, MergeError> {
    let headers: Vec<PartHeader> = records
        .iter()
        .map(|(path, r)| PartHeader {
            path: path.clone(),
            plan: r.plan.clone(),
            planned: r.planned,
            shard: r.shard,
            held: r.flights.len(),
        })
        .collect();
    check_parts(&headers)?;
    Ok(records
        .iter()
        .flat_map(|(_, r)| r.flights.iter().cloned())
        .collect())
}

/// Read `DIR/flights.json` (or the file itself, when a file is named).
pub fn read_record(path: &Path) -> Result<(String, ShardRecord), MergeError> {
    let file = if path.is_dir() {
        path.join(FLIGHTS_FILE)
    } else {
        path.to_path_buf()
    };
    let shown = file.display().to_string();
    let text = std::fs::read_to_string(&file).map_err(|source| MergeError::Read {
        path: shown.clone(),
        source,
    })?;
    let r: ShardRecord = serde_json::from_str(&text).map_err(|e| MergeError::Parse {
        path: shown.clone(),
        message: e.to_string(),
    })?;
    if r.format != 1 {
        return Err(MergeError::Parse {
            path: shown,
            message: format!("format {} (this build reads 1)", r.format),
        });
    }
    Ok((shown, r))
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
    // Drawn again from the seed (cheap, and the same draws the flight flew).
    let draws = scenario
        .for_seed(card.seed)
        .map(|(_, d)| d.into_iter().collect())
        .unwrap_or_default();
    SuiteFlight {
        draws,
        scenario: card.scenario.clone(),
        seed: card.seed,
        failed: verdicts
            .iter()
            .filter(|v| !v.passed)
            .map(|v| v.to_string())
            .collect(),
        checks: verdicts
            .iter()
            .map(|v| CheckRecord {
                check: v.expectation.to_string(),
                actual: v.actual.clone(),
                passed: v.passed,
            })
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

/// JUnit XML of every flight's checks (from the flights' own records, so a merge writes
/// the same file as the unsharded run, wall times aside).
pub fn junit(flights: &[SuiteFlight]) -> String {
    let per: Vec<FlightVerdicts> = flights
        .iter()
        .map(|f| FlightVerdicts {
            scenario: f.scenario.clone(),
            seed: f.seed,
            wall_s: f.card.wall_s,
            verdicts: f
                .checks
                .iter()
                .filter_map(|c| {
                    // Written from a parsed expectation, so it parses again.
                    Some(Verdict {
                        expectation: Expectation::parse(&c.check).ok()?,
                        actual: c.actual.clone(),
                        passed: c.passed,
                    })
                })
                .collect(),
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
                    checks: vec![],
                    draws: BTreeMap::new(),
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

    fn record(index: usize, count: usize, plan: &str, planned: usize) -> ShardRecord {
        let flights = (0..planned)
            .filter(|&k| Shard { index, count }.takes(k))
            .map(|k| SuiteFlight {
                scenario: "a".into(),
                seed: k as u64,
                card: card("a", k as u64, 0.01 * k as f64),
                failed: vec![],
                checks: vec![],
                draws: BTreeMap::new(),
            })
            .collect();
        ShardRecord {
            format: 1,
            plan: plan.into(),
            planned,
            shard: Shard { index, count },
            flights,
        }
    }

    #[test]
    fn shards_parse_and_split_round_robin_into_a_partition() {
        assert_eq!(Shard::parse("2/4").unwrap(), Shard { index: 2, count: 4 });
        for bad in ["0/4", "5/4", "1", "a/b", "1/0", "1/20000", ""] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        let all: Vec<usize> = (0..10).collect();
        let mut union: Vec<usize> = (1..=4)
            .flat_map(|i| Shard { index: i, count: 4 }.pick(&all))
            .collect();
        assert_eq!(Shard { index: 1, count: 4 }.pick(&all), [0, 4, 8]);
        union.sort();
        assert_eq!(union, all);
        assert_eq!(Shard::WHOLE.pick(&all), all);
    }

    #[test]
    fn merged_shards_summarise_as_the_whole_and_bad_sets_are_named() {
        let whole = merge(&[("w".into(), record(1, 1, "p", 7))]).unwrap();
        let parts: Vec<(String, ShardRecord)> = [3, 1, 2]
            .iter()
            .map(|&i| (format!("s{i}"), record(i, 3, "p", 7)))
            .collect();
        let mut merged = merge(&parts).unwrap();
        let mut whole = whole;
        assert_eq!(
            serde_json::to_string(&summarise(&mut merged)).unwrap(),
            serde_json::to_string(&summarise(&mut whole)).unwrap()
        );
        let err = |v: Vec<(String, ShardRecord)>| merge(&v).unwrap_err().to_string();
        assert!(err(vec![]).contains("nothing to merge"));
        let e = err(vec![
            ("s1".into(), record(1, 3, "p", 7)),
            ("s2".into(), record(2, 3, "p", 7)),
        ]);
        assert!(e.contains("shard 3/3 is missing"), "{e}");
        let e = err(vec![
            ("s1".into(), record(1, 2, "p", 7)),
            ("t1".into(), record(1, 2, "p", 7)),
        ]);
        assert!(e.contains("shard 1/2 is given twice (s1 and t1)"), "{e}");
        let e = err(vec![
            ("s1".into(), record(1, 2, "p", 7)),
            ("s2".into(), record(2, 2, "q", 7)),
        ]);
        assert!(e.contains("different suites"), "{e}");
        let e = err(vec![
            ("s1".into(), record(1, 2, "p", 7)),
            ("s2".into(), record(2, 3, "p", 7)),
        ]);
        assert!(e.contains("one of 3 shards"), "{e}");
        let mut short = record(2, 2, "p", 7);
        short.flights.pop();
        let e = err(vec![
            ("s1".into(), record(1, 2, "p", 7)),
            ("s2".into(), short),
        ]);
        assert!(e.contains("holds 2 flights, the plan gives it 3"), "{e}");
    }

    #[test]
    fn a_flights_file_reads_back_bit_for_bit_and_bad_files_are_named() {
        let d = std::env::temp_dir().join(format!("osprey-suite-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let mut r = record(1, 1, "p", 3);
        r.flights[1].card.pos_rms_m = 0.1 + 0.2; // a float with a long decimal expansion
        std::fs::write(d.join(FLIGHTS_FILE), serde_json::to_string(&r).unwrap()).unwrap();
        let (_, back) = read_record(&d).unwrap();
        assert_eq!(back, r);
        std::fs::write(d.join(FLIGHTS_FILE), "{\"format\": 1}").unwrap();
        let e = read_record(&d).unwrap_err().to_string();
        assert!(
            e.contains("flights.json: not a suite's flights.json"),
            "{e}"
        );
        let e = read_record(&d.join("nope")).unwrap_err().to_string();
        assert!(e.contains("cannot read"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
