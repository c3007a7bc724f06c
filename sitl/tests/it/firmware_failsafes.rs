//! Failsafes against real firmware (issue [firmware]): the mocap lost (the firmware's own
//! reaction and Osprey's guard), the link lost for a while, the companion gone for good
//! (killed: to the autopilot, silence that never ends), and LAND and disarm at the end —
//! each flown by real PX4 (`OSPREY_PX4_BIN`) and real ArduPilot (`OSPREY_ARDUPILOT_BIN`);
//! without a binary the test says it was skipped.

use std::path::PathBuf;

use osprey::config::Config;
use osprey::log::reader::{self, FlightLogData};
use osprey_sitl::fast::Scenario;
use osprey_sitl::firmware::FirmwareSpec;
use osprey_sitl::wire::{self, WireFlight, WireOptions};
use osprey_sitl::world::faults::{FaultKind, FaultSchedule};

/// Faults start here (world clock, s): well into the hover.
const AT: f64 = 8.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Fw {
    Px4,
    Ardupilot,
}

impl Fw {
    fn spec(self, test: &str) -> Option<FirmwareSpec> {
        let var = match self {
            Fw::Px4 => "OSPREY_PX4_BIN",
            Fw::Ardupilot => "OSPREY_ARDUPILOT_BIN",
        };
        match std::env::var_os(var) {
            Some(p) => Some(match self {
                Fw::Px4 => FirmwareSpec::Px4Sitl(PathBuf::from(p)),
                Fw::Ardupilot => FirmwareSpec::ArdupilotSitl(PathBuf::from(p)),
            }),
            None => {
                eprintln!("{test} ({self:?}): SKIPPED: set {var} (sitl/firmware/README.md)");
                None
            }
        }
    }
}

struct Run {
    f: WireFlight,
    log: FlightLogData,
    dir: PathBuf,
}

impl Drop for Run {
    fn drop(&mut self) {
        if std::env::var_os("OSPREY_KEEP_RUNS").is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn hover(tag: &str, mission_s: f64) -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("firmware-{tag}");
    s.duration_s = mission_s;
    s.payload.clear();
    s
}

fn fly(
    fw: Fw,
    test: &str,
    s: &Scenario,
    faults: FaultSchedule,
    params: &[(&str, f64)],
) -> Option<Run> {
    let spec = fw.spec(test)?;
    let dir = std::env::temp_dir().join(format!("osprey-fw-{test}-{fw:?}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let f = wire::run(
        s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.clone(),
            firmware: Some(spec),
            faults,
            firmware_params: params.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
            ..WireOptions::default()
        },
    )
    .unwrap();
    let log = reader::read_file(&f.report.log_path).unwrap();
    let r = Run { f, log, dir };
    r.print(test, fw);
    Some(r)
}

impl Run {
    fn print(&self, test: &str, fw: Fw) {
        let last = self.f.truth.last().map(|t| t.pos_w_m);
        eprintln!(
            "{test} ({fw:?}): {:.1} s simulated in {:.1} s; companion failsafes {:?}; \
             firmware failsafes {:?}; final phase {:?}; touchdown {:?}; last {last:?}",
            self.f.card.sim_s,
            self.f.card.wall_s,
            self.f.report.failsafes,
            self.f.autopilot_failsafes,
            self.f.report.final_phase,
            self.f.touchdown,
        );
        for e in &self.log.events {
            if e.msg.t_s >= AT - 0.5 && !e.msg.message.contains("arm Joints") {
                eprintln!("  {:7.2} {}: {}", e.msg.t_s, e.msg.name, e.msg.message);
            }
        }
    }

    fn has(&self, failsafe: &str) -> bool {
        self.f.report.failsafes.iter().any(|x| x == failsafe)
    }

    /// A message from `source` containing `text` in the companion's log (the firmware's
    /// STATUSTEXTs are there under "autopilot").
    fn logged(&self, source: &str, text: &str) -> bool {
        self.log
            .events
            .iter()
            .any(|e| e.msg.name == source && e.msg.message.contains(text))
    }

    fn ground_z(&self) -> f64 {
        self.f.truth[0].pos_w_m.z
    }

    /// On the ground at the end, not crashed, and it flew before.
    fn check_down(&self) {
        let top = self
            .f
            .truth
            .iter()
            .map(|t| t.pos_w_m.z)
            .fold(f64::MIN, f64::max);
        assert!(top > self.ground_z() + 0.5, "never took off (top {top} m)");
        let last = self.f.truth.last().unwrap();
        assert!(
            (last.pos_w_m.z - self.ground_z()).abs() < 0.05,
            "ended at z = {} (ground {})",
            last.pos_w_m.z,
            self.ground_z()
        );
        assert!(!self.f.card.crashed, "crashed");
        // PX4's own AUTO.LAND touched down at 1.24 m/s in every PX4 run here (the emulator's
        // LAND at 0.7): an open emulator-vs-PX4 row. Its blind Descend (no position) is a
        // constant 0.3 m/s² below hover by design: 1.07 m/s from a 1 m hover.
        let td = self.f.touchdown.expect("no touchdown recorded");
        assert!(td.speed_m_s <= 1.5, "touchdown at {} m/s", td.speed_m_s);
    }
}

fn mocap_lost_once(fw: Fw) {
    let test = "mocap_lost";
    let Some(r) = fly(
        fw,
        test,
        &hover("mocap-lost", 14.0),
        FaultSchedule::single(AT, AT + 30.0, FaultKind::MocapDropout),
        &[],
    ) else {
        return;
    };
    assert!(r.has("mocap_lost"), "{:?}", r.f.report.failsafes);
    assert!(r.logged("mission", "guard latched LAND"));
    r.check_down();
}

#[test]
fn given_the_mocap_lost_in_flight_then_the_guard_lands_px4() {
    mocap_lost_once(Fw::Px4);
}

#[test]
fn given_the_mocap_lost_in_flight_then_the_guard_lands_ardupilot() {
    mocap_lost_once(Fw::Ardupilot);
}

fn link_lost_once(fw: Fw) {
    let test = "link_lost";
    let Some(r) = fly(
        fw,
        test,
        &hover("link-lost", 14.0),
        FaultSchedule::single(AT, AT + 3.0, FaultKind::LinkSilent),
        &[],
    ) else {
        return;
    };
    r.check_down();
    // 3 s is longer than either firmware's loss timeout: the companion finds the hole in
    // the autopilot's stream and lands instead of resuming. PX4 had touched down in its
    // Position fallback; before this guard the resumed setpoints flew it back up.
    assert!(r.has("link_quiet"), "{:?}", r.f.report.failsafes);
    let td = r.f.touchdown.expect("a touchdown");
    let after =
        r.f.truth
            .iter()
            .filter(|t| t.t_s > td.time_s + 0.5)
            .map(|t| t.pos_w_m.z)
            .fold(f64::MIN, f64::max);
    assert!(
        after < r.ground_z() + 0.1,
        "flown back up after the touchdown at {:.2} s: {after:.3} m (ground {:.3})",
        td.time_s,
        r.ground_z()
    );
}

#[test]
fn given_the_link_silent_for_3_s_then_the_firmware_acts_px4() {
    link_lost_once(Fw::Px4);
}

#[test]
fn given_the_link_silent_for_3_s_then_the_firmware_acts_ardupilot() {
    link_lost_once(Fw::Ardupilot);
}

fn companion_gone_once(fw: Fw) {
    let test = "companion_gone";
    // PX4 lands with the barometer kept as the EKF's fallback height and the offboard-loss
    // action LAND (measured: touchdown 1.17 m/s, on the ground 0.4 m from where it was);
    // with PX4's defaults (no baro under vision-only, COM_OBL_RC_ACT Position) it ended
    // 6.9 m up, its flight task failing for want of a position. ArduPilot lands on its GCS
    // failsafe (hw/ardupilot.parm; measured: touchdown 0.59 m/s, 1.6 m from where it was);
    // without it GUIDED_NOGPS levelled, held and drifted 41 m in 126 s.
    let params: &[(&str, f64)] = match fw {
        // (SITL has no RC: the hw file's Altitude action assumes a safety pilot.)
        Fw::Px4 => &[("COM_OBL_RC_ACT", 4.0)],
        // ArduPilot: hw/ardupilot.parm's GCS failsafe on the companion's heartbeat.
        Fw::Ardupilot => &[],
    };
    let Some(r) = fly(
        fw,
        test,
        &hover("companion-gone", 14.0),
        FaultSchedule::single(AT, 1e9, FaultKind::LinkSilent),
        params,
    ) else {
        return;
    };
    r.check_down();
}

#[test]
fn given_the_companion_gone_mid_flight_then_the_firmware_lands_px4() {
    companion_gone_once(Fw::Px4);
}

#[test]
fn given_the_companion_gone_mid_flight_then_the_firmware_lands_ardupilot() {
    companion_gone_once(Fw::Ardupilot);
}
