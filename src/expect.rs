//! Pass/fail checks on a flight's scorecard: `osprey sitl --expect 'pos_rms_m<=0.03'` and a
//! scenario file's `[expect]` table (`pos_rms_m = "<= 0.03"`), so that a lab's CI can say
//! whether the vehicle still flies after a change of gain, config or model.
//!
//! An expectation is `KEY OP VALUE`: KEY a scorecard key (`Scorecard::rows`), OP one of
//! `<= < >= > == !=`, VALUE a number for the numeric keys, or text for the others
//! (`failsafes==none`, `crashed==false`, `autopilot==emulated-px4`). `failsafes` compares
//! as a set: `failsafes==none` holds when none fired, `failsafes!=mocap_lost` when that one
//! did not, `failsafes==mass_pinned` when exactly that one did. A numeric key that has no
//! value in this flight (`-`, e.g. `pos_rms_pickdrop_m` without a payload) fails any
//! comparison, by name: a check that cannot be evaluated must not pass.
//!
//! Pure: parse, then check against a [`Scorecard`]; the CLI prints and the JUnit writer
//! ([`junit_xml`]) reports.

use std::fmt;

use crate::scorecard::Scorecard;

/// The comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    Le,
    Lt,
    Ge,
    Gt,
    Eq,
    Ne,
}

impl Op {
    fn as_str(self) -> &'static str {
        match self {
            Op::Le => "<=",
            Op::Lt => "<",
            Op::Ge => ">=",
            Op::Gt => ">",
            Op::Eq => "==",
            Op::Ne => "!=",
        }
    }
}

/// One check.
#[derive(Debug, Clone, PartialEq)]
pub struct Expectation {
    pub key: String,
    pub op: Op,
    /// The right-hand side as written (trimmed).
    pub value: String,
    /// The number, for numeric keys.
    number: Option<f64>,
}

/// Why an expectation could not be read (a usage error: exit 2).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExpectError {
    #[error(
        "expectation {0:?}: expected KEY OP VALUE with OP one of <= < >= > == != (e.g. pos_rms_m<=0.03)"
    )]
    Syntax(String),
    #[error("expectation {text:?}: no scorecard key {key:?} (keys: {known})")]
    UnknownKey {
        text: String,
        key: String,
        known: String,
    },
    #[error("expectation {text:?}: {key} is a number, {value:?} is not")]
    NotANumber {
        text: String,
        key: String,
        value: String,
    },
    #[error("expectation {text:?}: {key} is text: only == and != compare it")]
    TextOrder { text: String, key: String },
}

/// The verdict on one flight.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub expectation: Expectation,
    /// The flight's value as the scorecard shows it (`-` for none).
    pub actual: String,
    pub passed: bool,
}

impl fmt::Display for Expectation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}{}", self.key, self.op.as_str(), self.value)
    }
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.passed {
            write!(f, "ok   {} ({})", self.expectation, self.actual)
        } else {
            write!(
                f,
                "FAIL {}: {} is {} (bound {} {})",
                self.expectation,
                self.expectation.key,
                self.actual,
                self.expectation.op.as_str(),
                self.expectation.value
            )
        }
    }
}

/// Keys whose values are text (the rest are numbers).
const TEXT_KEYS: [&str; 8] = [
    "scenario",
    "controller",
    "gains",
    "attitude",
    "autopilot",
    "mode",
    "failsafes",
    "crashed",
];

fn known_keys() -> Vec<&'static str> {
    // The keys of any scorecard: the rows are fixed by the struct.
    Scorecard::key_names().to_vec()
}

impl Expectation {
    /// `KEY OP VALUE`, spaces allowed around OP.
    pub fn parse(text: &str) -> Result<Self, ExpectError> {
        let t = text.trim();
        // Two-character operators first, so that "<=" is not read as "<".
        let ops = [
            ("<=", Op::Le),
            (">=", Op::Ge),
            ("==", Op::Eq),
            ("!=", Op::Ne),
            ("<", Op::Lt),
            (">", Op::Gt),
        ];
        let (at, len, op) = ops
            .iter()
            .filter_map(|(s, op)| t.find(s).map(|i| (i, s.len(), *op)))
            .min_by_key(|(i, len, _)| (*i, std::cmp::Reverse(*len)))
            .ok_or_else(|| ExpectError::Syntax(text.to_string()))?;
        let key = t[..at].trim();
        let value = t[at + len..].trim();
        if key.is_empty() || value.is_empty() || value.starts_with(['=', '<', '>']) {
            return Err(ExpectError::Syntax(text.to_string()));
        }
        Self::new(text, key, op, value)
    }

    /// A scenario file's `KEY = "OP VALUE"` entry.
    pub fn from_table_entry(key: &str, condition: &str) -> Result<Self, ExpectError> {
        Self::parse(&format!("{key}{}", condition.trim()))
    }

    fn new(text: &str, key: &str, op: Op, value: &str) -> Result<Self, ExpectError> {
        let known = known_keys();
        if !known.contains(&key) {
            return Err(ExpectError::UnknownKey {
                text: text.to_string(),
                key: key.to_string(),
                known: known.join(", "),
            });
        }
        let is_text = TEXT_KEYS.contains(&key);
        if is_text && !matches!(op, Op::Eq | Op::Ne) {
            return Err(ExpectError::TextOrder {
                text: text.to_string(),
                key: key.to_string(),
            });
        }
        let number = if is_text {
            None
        } else {
            match value.parse::<f64>() {
                Ok(v) if v.is_finite() => Some(v),
                _ => {
                    return Err(ExpectError::NotANumber {
                        text: text.to_string(),
                        key: key.to_string(),
                        value: value.to_string(),
                    });
                }
            }
        };
        Ok(Self {
            key: key.to_string(),
            op,
            value: value.to_string(),
            number,
        })
    }

    /// Check one flight.
    pub fn check(&self, card: &Scorecard) -> Verdict {
        let actual = card
            .rows()
            .into_iter()
            .find(|(k, _)| *k == self.key)
            .map_or_else(|| "-".to_string(), |(_, v)| v);
        let passed = match self.number {
            Some(bound) => match self.numeric_value(card) {
                Some(v) => match self.op {
                    Op::Le => v <= bound,
                    Op::Lt => v < bound,
                    Op::Ge => v >= bound,
                    Op::Gt => v > bound,
                    Op::Eq => v == bound,
                    Op::Ne => v != bound,
                },
                None => false,
            },
            None => {
                let same = if self.key == "failsafes" {
                    let set = |s: &str| -> Vec<String> {
                        let mut v: Vec<String> = s
                            .split(',')
                            .map(|x| x.trim().to_string())
                            .filter(|x| !x.is_empty() && x != "none")
                            .collect();
                        v.sort();
                        v.dedup();
                        v
                    };
                    let want = set(&self.value);
                    let have = set(&actual);
                    // `!=NAME`: that one did not fire; `==` the exact set.
                    match self.op {
                        Op::Ne if !want.is_empty() => {
                            return self.verdict(actual, !want.iter().any(|w| have.contains(w)));
                        }
                        _ => want == have,
                    }
                } else {
                    actual == self.value
                };
                match self.op {
                    Op::Eq => same,
                    _ => !same,
                }
            }
        };
        self.verdict(actual, passed)
    }

    fn verdict(&self, actual: String, passed: bool) -> Verdict {
        Verdict {
            expectation: self.clone(),
            actual,
            passed,
        }
    }

    /// The flight's value of a numeric key, unrounded (`rows` rounds for display).
    fn numeric_value(&self, c: &Scorecard) -> Option<f64> {
        c.number(&self.key)
    }
}

/// Every expectation on one flight.
pub fn check_all(expectations: &[Expectation], card: &Scorecard) -> Vec<Verdict> {
    expectations.iter().map(|e| e.check(card)).collect()
}

fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            // XML 1.0 has no place for other control characters.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => o.push(' '),
            c => o.push(c),
        }
    }
    o
}

/// One flight's verdicts, for [`junit_xml`].
#[derive(Debug, Clone)]
pub struct FlightVerdicts {
    pub scenario: String,
    pub seed: u64,
    pub wall_s: f64,
    pub verdicts: Vec<Verdict>,
}

/// JUnit XML (the format GitHub, GitLab and Jenkins read): one `<testsuite>` per scenario,
/// one `<testcase>` per flight × check, a `<failure>` naming value and bound where it failed.
pub fn junit_xml(suite_name: &str, flights: &[FlightVerdicts]) -> String {
    let tests: usize = flights.iter().map(|f| f.verdicts.len()).sum();
    let failures: usize = flights
        .iter()
        .map(|f| f.verdicts.iter().filter(|v| !v.passed).count())
        .sum();
    let time: f64 = flights.iter().map(|f| f.wall_s).sum();
    let mut o = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    o.push_str(&format!(
        "<testsuites name=\"{}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"0\" time=\"{time:.3}\">\n",
        xml_escape(suite_name)
    ));
    let mut scenarios: Vec<&str> = flights.iter().map(|f| f.scenario.as_str()).collect();
    scenarios.dedup();
    for sc in scenarios {
        let fl: Vec<&FlightVerdicts> = flights.iter().filter(|f| f.scenario == sc).collect();
        let n: usize = fl.iter().map(|f| f.verdicts.len()).sum();
        let nf: usize = fl
            .iter()
            .map(|f| f.verdicts.iter().filter(|v| !v.passed).count())
            .sum();
        let t: f64 = fl.iter().map(|f| f.wall_s).sum();
        o.push_str(&format!(
            "  <testsuite name=\"{}\" tests=\"{n}\" failures=\"{nf}\" errors=\"0\" skipped=\"0\" time=\"{t:.3}\">\n",
            xml_escape(sc)
        ));
        for f in fl {
            // The flight's time on its first case, so that the suite's time adds up.
            for (i, v) in f.verdicts.iter().enumerate() {
                let name = format!("{} seed {}: {}", f.scenario, f.seed, v.expectation);
                let t = if i == 0 { f.wall_s } else { 0.0 };
                o.push_str(&format!(
                    "    <testcase classname=\"osprey.sitl.{}\" name=\"{}\" time=\"{t:.3}\"",
                    xml_escape(&f.scenario),
                    xml_escape(&name)
                ));
                if v.passed {
                    o.push_str("/>\n");
                } else {
                    let msg = format!(
                        "{} is {} (bound {} {})",
                        v.expectation.key,
                        v.actual,
                        v.expectation.op.as_str(),
                        v.expectation.value
                    );
                    o.push_str(&format!(
                        ">\n      <failure message=\"{}\" type=\"expectation\">{}</failure>\n    </testcase>\n",
                        xml_escape(&msg),
                        xml_escape(&v.to_string())
                    ));
                }
            }
        }
        o.push_str("  </testsuite>\n");
    }
    o.push_str("</testsuites>\n");
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn card() -> Scorecard {
        serde_json::from_str(
            r#"{"scenario":"paper-lemniscate","controller":"adaptive","gains":"default",
            "attitude":"px4","autopilot":"emulated-px4","mode":"wire","seed":1,"sim_s":72.5,
            "wall_s":2.7,"pos_rms_m":0.0111,"pos_max_m":0.05,"pos_rms_pickdrop_m":null,
            "att_rms_rad":0.02,"pitch_arm_rms_rad":0.01,"ee_rms_m":0.02,
            "mass_final_rel_err":0.01,"mass_settle_s":1.0,"mass_step_settle_s":0.9,
            "touchdown_m_s":0.71,"latency_p50_us":40.0,"latency_p99_us":90.0,
            "frames_rx":8700,"frames_dropped":0,"setpoints_tx":8700,
            "failsafes":["mass_pinned"],"crashed":false}"#,
        )
        .unwrap()
    }

    #[test]
    fn numbers_compare_unrounded_and_both_spellings_parse() {
        let c = card();
        let ok = |s: &str| Expectation::parse(s).unwrap().check(&c).passed;
        assert!(ok("pos_rms_m<=0.03"));
        assert!(ok("pos_rms_m <= 0.0111"));
        assert!(!ok("pos_rms_m<0.0111"));
        assert!(!ok("pos_rms_m<=0.001"));
        assert!(ok("frames_dropped==0"));
        assert!(ok("touchdown_m_s < 1.0"));
        assert!(ok("sim_s>=70"));
        let e = Expectation::from_table_entry("pos_rms_m", "<= 0.03").unwrap();
        assert_eq!(e.to_string(), "pos_rms_m<=0.03");
        assert!(e.check(&c).passed);
    }

    #[test]
    fn a_key_without_a_value_fails_every_comparison() {
        let c = card();
        for s in [
            "pos_rms_pickdrop_m<=1",
            "pos_rms_pickdrop_m>=0",
            "mocap_age_p99_ms<=100",
        ] {
            let v = Expectation::parse(s).unwrap().check(&c);
            assert!(!v.passed, "{s}");
            assert_eq!(v.actual, "-");
            assert!(v.to_string().contains("is - (bound"), "{v}");
        }
    }

    #[test]
    fn failsafes_compare_as_a_set_and_text_keys_by_equality() {
        let c = card();
        let ok = |s: &str| Expectation::parse(s).unwrap().check(&c).passed;
        assert!(!ok("failsafes==none"));
        assert!(ok("failsafes!=none"));
        assert!(ok("failsafes==mass_pinned"));
        assert!(ok("failsafes!=mocap_lost"));
        assert!(!ok("failsafes!=mass_pinned"));
        assert!(ok("crashed==false"));
        assert!(ok("autopilot==emulated-px4"));
        assert!(!ok("autopilot!=emulated-px4"));
        let mut clean = c.clone();
        clean.failsafes.clear();
        assert!(
            Expectation::parse("failsafes==none")
                .unwrap()
                .check(&clean)
                .passed
        );
    }

    #[test]
    fn a_failed_check_names_its_value_and_bound() {
        let v = Expectation::parse("pos_rms_m<=0.001")
            .unwrap()
            .check(&card());
        assert!(!v.passed);
        assert_eq!(
            v.to_string(),
            "FAIL pos_rms_m<=0.001: pos_rms_m is 0.0111 (bound <= 0.001)"
        );
    }

    #[test]
    fn bad_expectations_are_typed_usage_errors() {
        assert!(matches!(
            Expectation::parse("pos_rms_m 0.03"),
            Err(ExpectError::Syntax(_))
        ));
        assert!(matches!(
            Expectation::parse("<=0.03"),
            Err(ExpectError::Syntax(_))
        ));
        assert!(matches!(
            Expectation::parse("pos_rms_m<=>0.03"),
            Err(ExpectError::Syntax(_))
        ));
        let e = Expectation::parse("pos_rmss<=0.03").unwrap_err();
        assert!(e.to_string().contains("pos_rms_m"), "{e}: lists the keys");
        assert!(matches!(
            Expectation::parse("pos_rms_m<=fast"),
            Err(ExpectError::NotANumber { .. })
        ));
        assert!(matches!(
            Expectation::parse("pos_rms_m<=NaN"),
            Err(ExpectError::NotANumber { .. })
        ));
        assert!(matches!(
            Expectation::parse("failsafes<=none"),
            Err(ExpectError::TextOrder { .. })
        ));
    }

    #[test]
    fn junit_has_one_case_per_flight_and_check_and_escapes_what_it_quotes() {
        let c = card();
        let ex: Vec<Expectation> = ["pos_rms_m<=0.03", "pos_rms_m<0.001", "failsafes==none"]
            .iter()
            .map(|s| Expectation::parse(s).unwrap())
            .collect();
        let f = FlightVerdicts {
            scenario: "a<b&c".into(),
            seed: 3,
            wall_s: 1.5,
            verdicts: check_all(&ex, &c),
        };
        let x = junit_xml("osprey sitl", &[f]);
        assert!(x.contains("tests=\"3\" failures=\"2\""), "{x}");
        assert_eq!(x.matches("<testcase ").count(), 3);
        assert_eq!(x.matches("<failure ").count(), 2);
        assert!(x.contains("a&lt;b&amp;c seed 3: pos_rms_m&lt;=0.03"), "{x}");
        assert!(!x.contains("a<b"), "{x}");
    }
}
