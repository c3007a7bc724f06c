//! Preflight checks against the real devices, without arming (`osprey check`, and the first
//! phase of `osprey fly`): autopilot heartbeat and the parameters that decide how it reads
//! our setpoints; the mocap stream, its bodies and rate; the servos; the arm policy, when
//! `arm.policy_onnx` names one (loaded and checked against its spec).
//!
//! Every check produces a line that names what was looked at and, on failure, what to do.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::config::{AutopilotProfile, Config};
use crate::io::dynamixel::arm::Arm;
use crate::io::mavlink::{Link, LinkOptions};
use crate::io::natnet::{ClientOptions, NatNetClient};
use crate::time::Clock;

/// One check's result.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckLine {
    pub name: &'static str,
    pub ok: bool,
    pub detail: String,
}

/// What to check and how long to listen.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    pub heartbeat_timeout: Duration,
    pub mocap_window: Duration,
    pub min_mocap_rate_hz: f64,
    pub arm: bool,
    pub natnet: ClientOptions,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            heartbeat_timeout: Duration::from_secs(5),
            mocap_window: Duration::from_secs(1),
            min_mocap_rate_hz: 100.0,
            arm: true,
            natnet: ClientOptions::default(),
        }
    }
}

fn line(name: &'static str, ok: bool, detail: impl Into<String>) -> CheckLine {
    CheckLine {
        name,
        ok,
        detail: detail.into(),
    }
}

/// Run every check; a device that cannot be opened fails its lines and the others still run.
pub fn preflight(cfg: &Config, opts: &CheckOptions, clock: Arc<dyn Clock>) -> Vec<CheckLine> {
    let mut out = Vec::new();
    autopilot(cfg, opts, clock.clone(), &mut out);
    mocap(cfg, opts, clock, &mut out);
    if opts.arm {
        servos(cfg, &mut out);
        out.extend(policy(cfg));
    }
    out
}

fn autopilot(cfg: &Config, opts: &CheckOptions, clock: Arc<dyn Clock>, out: &mut Vec<CheckLine>) {
    let conn = &cfg.autopilot.connection;
    let link = LinkOptions::from_config(&cfg.autopilot).and_then(|mut o| {
        o.clock = clock;
        Link::open(o)
    });
    let link = match link {
        Ok(l) => l,
        Err(e) => {
            out.push(line("autopilot link", false, format!("{conn}: {e}")));
            return;
        }
    };
    match link.wait_for_autopilot(opts.heartbeat_timeout) {
        Ok(s) => out.push(line(
            "autopilot heartbeat",
            true,
            format!(
                "system {} component {} on {conn}, mode {}, {}",
                s.sysid,
                s.compid,
                s.mode.map_or("?".into(), |m| m.name()),
                if s.armed { "ARMED" } else { "disarmed" }
            ),
        )),
        Err(e) => {
            out.push(line(
                "autopilot heartbeat",
                false,
                format!("{e} (connection {conn}: is the autopilot powered and the port right?)"),
            ));
            return;
        }
    }
    if link.status().armed {
        out.push(line(
            "autopilot disarmed",
            false,
            "the autopilot is already armed: disarm before a preflight",
        ));
    }
    match cfg.autopilot.profile {
        AutopilotProfile::Ardupilot => {
            match link.check_guid_options() {
                Ok(v) => out.push(line(
                    "GUID_OPTIONS",
                    true,
                    format!("{v}: bit 3 set, thrust is thrust"),
                )),
                Err(e) => out.push(line("GUID_OPTIONS", false, e.to_string())),
            }
            // With the boost on, GUIDED_NOGPS multiplies Osprey's thrust by 1/cos(tilt).
            match link.read_param("ATC_ANGLE_BOOST") {
                Ok(v) => out.push(line(
                    "ATC_ANGLE_BOOST",
                    v == 0.0,
                    if v == 0.0 {
                        "0: the thrust flies as sent".to_string()
                    } else {
                        format!(
                            "{v}: ArduPilot boosts the thrust by 1/cos(tilt) (6 % at 20°); set 0 (hw/ardupilot.parm)"
                        )
                    },
                )),
                Err(e) => out.push(line("ATC_ANGLE_BOOST", false, e.to_string())),
            }
        }
        AutopilotProfile::Px4 => match link.read_param("COM_OF_LOSS_T") {
            Ok(v) => out.push(line(
                "COM_OF_LOSS_T",
                v.is_finite() && v > 0.0 && v <= 2.0,
                format!("{v} s (offboard loss time; > 2 s flies on stale setpoints too long)"),
            )),
            Err(e) => out.push(line("COM_OF_LOSS_T", false, e.to_string())),
        },
    }
}

fn mocap(cfg: &Config, opts: &CheckOptions, clock: Arc<dyn Clock>, out: &mut Vec<CheckLine>) {
    let m = &cfg.mocap;
    let mut client = match NatNetClient::connect(m, opts.natnet.clone(), clock) {
        Ok(c) => c,
        Err(e) => {
            out.push(line("mocap server", false, e.to_string()));
            return;
        }
    };
    out.push(line(
        "mocap server",
        true,
        format!("{} NatNet {:?}", m.server_addr, client.version()),
    ));
    let models = client.models();
    let names: Vec<String> = models.rigid_bodies.iter().map(|b| b.name.clone()).collect();
    let mut bodies = vec![m.vehicle_body.clone()];
    bodies.extend(m.target_body.clone());
    for b in &bodies {
        let found = models.rigid_body_id(b).is_some();
        out.push(line(
            "mocap body",
            found,
            if found {
                format!("`{b}` defined")
            } else {
                format!("`{b}` is not a rigid body in Motive (it has: {names:?})")
            },
        ));
    }
    let started = Instant::now();
    let (mut frames, mut vehicle) = (0u64, 0u64);
    let mut ages_ms = Vec::new();
    while started.elapsed() < opts.mocap_window {
        match client.recv_frame(Duration::from_millis(50)) {
            Ok(Some(r)) => {
                frames += 1;
                if let Some(c) = r.capture {
                    ages_ms.push(r.rx.secs_since(c) * 1e3);
                }
                let s = client.sample(&r);
                if s.vehicle.is_ok_and(|p| p.tracking_valid) {
                    vehicle += 1;
                }
            }
            Ok(None) => {}
            Err(e) => {
                out.push(line("mocap stream", false, e.to_string()));
                return;
            }
        }
    }
    let secs = started.elapsed().as_secs_f64();
    // How old the poses are when read (Motive's latency, the network, this host's queue):
    // the vision forwarded to the EKF must be younger than autopilot.vision_max_age_ms.
    let limit_ms = cfg.autopilot.vision_max_age_ms;
    let c = client.counters();
    match crate::scorecard::percentile(&ages_ms, 99.0) {
        Some(p99) => out.push(line(
            "mocap age",
            p99 <= limit_ms,
            format!(
                "p99 {p99:.1} ms camera → read (limit autopilot.vision_max_age_ms = {limit_ms} \
                 ms); {} duplicate and {} out-of-order frames dropped; arrival stamps: {}",
                c.frames_duplicate,
                c.frames_out_of_order,
                match client.arrival_source() {
                    crate::io::natnet::ArrivalSource::Kernel => "kernel",
                    crate::io::natnet::ArrivalSource::ReadTime => "read time (no kernel stamps)",
                }
            ),
        )),
        None if frames > 0 => out.push(line(
            "mocap age",
            false,
            "unknown: no server clock rate (is the command channel blocked?), so no frame's \
             age can be measured"
                .to_string(),
        )),
        None => {}
    }
    let rate = vehicle as f64 / secs;
    out.push(line(
        "mocap rate",
        rate >= opts.min_mocap_rate_hz,
        format!(
            "{rate:.1} Hz tracked `{}` ({frames} frames in {secs:.2} s; need ≥ {} Hz)",
            m.vehicle_body, opts.min_mocap_rate_hz
        ),
    ));
}

/// The configured arm policy, loaded as `osprey fly` loads it (`None`: none configured).
pub fn policy(cfg: &Config) -> Option<CheckLine> {
    let (onnx, _) = crate::runtime::policy_goals::configured_paths(cfg)?;
    Some(match crate::runtime::policy_goals::load(cfg) {
        Ok(Some(g)) => {
            let spec = g.policy().spec();
            line(
                "arm policy",
                true,
                format!(
                    "{} ({} observation, sha256 {}…)",
                    onnx.display(),
                    spec.observation.kind,
                    spec.onnx_sha256.get(..12).unwrap_or("")
                ),
            )
        }
        Ok(None) => line("arm policy", true, "none configured"),
        Err(e) => line(
            "arm policy",
            false,
            format!(
                "{e}; {}",
                crate::runtime::policy_goals::PolicyGoals::model_path_hint(&onnx)
            ),
        ),
    })
}

fn servos(cfg: &Config, out: &mut Vec<CheckLine>) {
    let mut arm = match Arm::open(&cfg.arm, None, None) {
        Ok(a) => a,
        Err(e) => {
            out.push(line("servo bus", false, format!("{}: {e}", cfg.arm.port)));
            return;
        }
    };
    for id in arm.ids() {
        match arm.ping_checked(id) {
            Ok(p) => out.push(line(
                "servo",
                !p.alert,
                format!(
                    "id {id}: model {} firmware {}{}",
                    p.model,
                    p.firmware,
                    if p.alert {
                        ", ALERT set (hardware error)"
                    } else {
                        ""
                    }
                ),
            )),
            Err(e) => out.push(line("servo", false, format!("id {id}: {e}"))),
        }
    }
    match arm.health() {
        Ok(h) => {
            for s in h {
                out.push(line(
                    "servo health",
                    !s.low_voltage && !s.hot,
                    format!(
                        "id {}: {:.1} V, {:.0} °C",
                        s.servo_id, s.input_voltage_v, s.temperature_c
                    ),
                ));
            }
        }
        Err(e) => out.push(line("servo health", false, e.to_string())),
    }
}

#[cfg(test)]
mod policy_tests {
    use super::*;
    use crate::arm::onnx;
    use crate::arm::spec::{sha256_hex, tests::example};

    #[test]
    fn given_a_configured_policy_then_the_check_loads_it_or_says_what_is_wrong() {
        let mut cfg = Config::default();
        assert!(policy(&cfg).is_none(), "no policy configured: no line");
        let dir = tempfile::tempdir().unwrap();
        let m = dir.path().join("p.onnx");
        cfg.arm.policy_onnx = Some(m.display().to_string());
        let layers = onnx::random_mlp(&[7, 8, 2], 4);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        std::fs::write(
            dir.path().join("p.json"),
            example(sha256_hex(&bytes)).to_json(),
        )
        .unwrap();
        let missing = policy(&cfg).unwrap();
        assert!(
            !missing.ok && missing.detail.contains("train --out"),
            "{missing:?}"
        );
        std::fs::write(&m, &bytes).unwrap();
        let ok = policy(&cfg).unwrap();
        assert!(ok.ok && ok.detail.contains("paper observation"), "{ok:?}");
    }
}
