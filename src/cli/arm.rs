//! `osprey arm check` and `osprey arm move`: the servo bus from the bench. `osprey arm
//! runtime`: where the arm policy's ONNX Runtime library comes from (provisioning it into
//! the cache if it is not there: `osprey::arm::ort_runtime`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail};
use clap::{Args, Subcommand};
use osprey::config::{ArmConfig, Config};
use osprey::io::dynamixel::{Arm, DxlError, HardwareErrors, JointMap, ports, xh430};

#[derive(Debug, Subcommand)]
pub enum ArmCmd {
    /// Ping the configured servos; report model, position (ticks and joint angle), input
    /// voltage, temperature and hardware errors. Exits 1 naming any servo that did not answer
    /// or is unhealthy.
    Check {
        #[command(flatten)]
        bus: BusArgs,
        /// One JSON object on stdout instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Move both joints slowly (arm.bench_velocity_rad_s) to the given angles and hold there.
    Move {
        #[command(flatten)]
        bus: BusArgs,
        /// Joint angles η1,η2 in radians, paper convention (4.71,0 = hanging down).
        #[arg(long, value_name = "A,B", allow_hyphen_values = true, value_parser = parse_joints)]
        joints: [f64; 2],
        /// Profile velocity, rad/s (default arm.bench_velocity_rad_s; never above
        /// arm.profile_velocity_rad_s).
        #[arg(long)]
        velocity: Option<f64>,
        /// Give up waiting for the arm to arrive after this long, s.
        #[arg(long, default_value_t = 30.0)]
        wait_s: f64,
        /// Turn torque off once there (the arm goes limp) instead of holding.
        #[arg(long)]
        release: bool,
    },
    /// Find the ONNX Runtime library the arm policy runs on (ORT_DYLIB_PATH, else the
    /// cache, else provision it into the cache), load it, and print its path. Exits 1 naming
    /// what is missing. Run it once on a vehicle or in an image build to have it in place.
    Runtime,
}

#[derive(Debug, Args)]
pub struct BusArgs {
    /// Config file (its [arm] section); defaults are used without one.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serial device, overriding arm.port.
    #[arg(long)]
    port: Option<PathBuf>,
    /// Bus rate, overriding arm.baud.
    #[arg(long)]
    baud: Option<u32>,
}

fn parse_joints(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [a, b] = parts.as_slice() else {
        return Err(format!("expected two angles A,B in radians, got {s:?}"));
    };
    let p = |x: &str| {
        x.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{x:?} is not an angle in radians"))
    };
    Ok([p(a)?, p(b)?])
}

pub fn run(cmd: ArmCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        ArmCmd::Check { bus, json } => check(&bus, json),
        ArmCmd::Move {
            bus,
            joints,
            velocity,
            wait_s,
            release,
        } => move_to(&bus, joints, velocity, wait_s, release),
        ArmCmd::Runtime => runtime(),
    }
}

fn runtime() -> anyhow::Result<ExitCode> {
    use osprey::arm::ort_runtime;
    if let Err(e) = ort_runtime::environment() {
        eprintln!("error: {e}");
        return Ok(ExitCode::from(super::EXIT_RUNTIME));
    }
    let Some((path, source)) = ort_runtime::loaded_library() else {
        eprintln!("error: ONNX Runtime reported loaded, but no library path was recorded");
        return Ok(ExitCode::from(super::EXIT_RUNTIME));
    };
    println!(
        "ONNX Runtime {} from {} ({source:?})",
        ort_runtime::ORT_VERSION,
        path.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn load(bus: &BusArgs) -> anyhow::Result<(ArmConfig, PathBuf, u32)> {
    let config = match &bus.config {
        Some(f) => Config::load(f)?.arm,
        None => Config::default().arm,
    };
    let port = bus
        .port
        .clone()
        .unwrap_or_else(|| PathBuf::from(&config.port));
    let baud = bus.baud.unwrap_or(config.baud);
    Ok((config, port, baud))
}

fn open(config: &ArmConfig, port: &Path, baud: u32) -> anyhow::Result<Arm> {
    Arm::open(config, Some(port), Some(baud)).map_err(|e| {
        let found = ports::available();
        let hint = if found.is_empty() {
            "no serial ports found: is the U2D2 plugged in?".to_string()
        } else {
            let list: Vec<String> = found
                .iter()
                .map(|p| {
                    let tag = if p.looks_like_u2d2() { " (U2D2)" } else { "" };
                    format!("{}{tag}", p.name)
                })
                .collect();
            format!("serial ports present: {}", list.join(", "))
        };
        anyhow!("{:#} ({hint})", anyhow::Error::new(e))
    })
}

/// What `arm check` found about one servo.
#[derive(Debug, serde::Serialize)]
struct ServoReport {
    id: u8,
    joint: &'static str,
    ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    model: Option<u16>,
    #[serde(skip_serializing_if = "Option::is_none")]
    firmware: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    position_ticks: Option<i32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    position_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    input_voltage_v: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    temperature_c: Option<f64>,
    hardware_errors: Vec<&'static str>,
    warnings: Vec<String>,
}

struct Probe {
    model: u16,
    firmware: u8,
    ticks: i32,
    volts: f64,
    temp_c: f64,
    errors: HardwareErrors,
}

fn probe(arm: &mut Arm, id: u8) -> Result<Probe, DxlError> {
    let info = arm.link_mut().ping(id)?;
    let link = arm.link_mut();
    let ticks = link.read_u32(id, xh430::PRESENT_POSITION)? as i32;
    let volts =
        f64::from(link.read_u16(id, xh430::PRESENT_INPUT_VOLTAGE)?) * xh430::VOLT_PER_VOLTAGE_UNIT;
    let temp_c = f64::from(link.read_u8(id, xh430::PRESENT_TEMPERATURE)?);
    let errors = HardwareErrors(link.read_u8(id, xh430::HARDWARE_ERROR_STATUS)?);
    Ok(Probe {
        model: info.model,
        firmware: info.firmware,
        ticks,
        volts,
        temp_c,
        errors,
    })
}

fn report(arm: &mut Arm, config: &ArmConfig, joint: &'static str, map: JointMap) -> ServoReport {
    let id = map.servo_id;
    let mut r = ServoReport {
        id,
        joint,
        ok: false,
        error: None,
        model: None,
        firmware: None,
        position_ticks: None,
        position_rad: None,
        input_voltage_v: None,
        temperature_c: None,
        hardware_errors: Vec::new(),
        warnings: Vec::new(),
    };
    match probe(arm, id) {
        Err(e) => r.error = Some(e.to_string()),
        Ok(p) => {
            r.model = Some(p.model);
            r.firmware = Some(p.firmware);
            r.position_ticks = Some(p.ticks);
            r.position_rad = Some(map.angle_rad(p.ticks));
            r.input_voltage_v = Some(p.volts);
            r.temperature_c = Some(p.temp_c);
            r.hardware_errors = p.errors.names();
            r.ok = true;
            if p.model != xh430::MODEL_NUMBER {
                r.ok = false;
                r.error = Some(
                    DxlError::WrongModel {
                        id,
                        model: p.model,
                        expected: xh430::MODEL_NUMBER,
                    }
                    .to_string(),
                );
            } else if !p.errors.is_empty() {
                r.ok = false;
                r.error = Some(
                    DxlError::Hardware {
                        id,
                        errors: p.errors,
                    }
                    .to_string(),
                );
            }
            if p.volts < config.min_voltage_v {
                r.warnings.push(format!(
                    "input voltage {:.1} V is below arm.min_voltage_v = {} V",
                    p.volts, config.min_voltage_v
                ));
            }
            if p.temp_c > config.max_temperature_c {
                r.warnings.push(format!(
                    "temperature {} °C is above arm.max_temperature_c = {} °C",
                    p.temp_c, config.max_temperature_c
                ));
            }
            let angle = map.angle_rad(p.ticks);
            if !(map.min_rad..=map.max_rad).contains(&angle) {
                r.warnings.push(format!(
                    "joint angle {angle:.3} rad is outside its limits [{}, {}] rad",
                    map.min_rad, map.max_rad
                ));
            }
        }
    }
    r
}

fn check(bus: &BusArgs, json: bool) -> anyhow::Result<ExitCode> {
    let (config, port, baud) = load(bus)?;
    let mut arm = open(&config, &port, baud)?;
    let maps = *arm.joints();
    let reports = vec![
        report(&mut arm, &config, "joint1", maps[0]),
        report(&mut arm, &config, "joint2", maps[1]),
    ];
    let latency = ports::latency_timer_ms(&port);
    let latency_warning = latency
        .filter(|ms| *ms > 1)
        .map(|ms| format!("FTDI latency timer is {ms} ms: set it to 1 ms (see hw/ udev rule)"));
    if json {
        let out = serde_json::json!({
            "port": port.display().to_string(),
            "baud": baud,
            "latency_timer_ms": latency,
            "servos": reports,
            "stats": arm.stats(),
        });
        println!("{out}");
    } else {
        println!("servo bus {} at {baud} baud", port.display());
        for r in &reports {
            print_report(r);
        }
        if let Some(w) = &latency_warning {
            println!("warning: {w}");
        }
    }
    // Every message names its servo id ("servo id 2 did not answer ping within 20 ms").
    let failures: Vec<String> = reports
        .iter()
        .filter(|r| !r.ok)
        .map(|r| {
            r.error
                .clone()
                .unwrap_or_else(|| format!("servo id {} failed", r.id))
        })
        .collect();
    if !failures.is_empty() {
        bail!("{}", failures.join("; "));
    }
    Ok(ExitCode::SUCCESS)
}

fn print_report(r: &ServoReport) {
    match (&r.error, r.model) {
        (Some(e), None) => println!("servo id {} ({}): FAIL: {e}", r.id, r.joint),
        _ => {
            println!(
                "servo id {} ({}): model {} firmware {}: {}",
                r.id,
                r.joint,
                r.model.unwrap_or(0),
                r.firmware.unwrap_or(0),
                if r.ok { "ok" } else { "FAIL" }
            );
            println!(
                "  position {} ticks = {:.4} rad, input {:.1} V, {} °C, hardware errors: {}",
                r.position_ticks.unwrap_or(0),
                r.position_rad.unwrap_or(f64::NAN),
                r.input_voltage_v.unwrap_or(f64::NAN),
                r.temperature_c.unwrap_or(f64::NAN),
                if r.hardware_errors.is_empty() {
                    "none".to_string()
                } else {
                    r.hardware_errors.join(", ")
                }
            );
            if let Some(e) = &r.error {
                println!("  {e}");
            }
        }
    }
    for w in &r.warnings {
        println!("  warning: {w}");
    }
}

fn move_to(
    bus: &BusArgs,
    joints: [f64; 2],
    velocity: Option<f64>,
    wait_s: f64,
    release: bool,
) -> anyhow::Result<ExitCode> {
    let (config, port, baud) = load(bus)?;
    let mut arm = open(&config, &port, baud)?;
    arm.configure()?;
    let v = velocity
        .unwrap_or(config.bench_velocity_rad_s)
        .clamp(1e-3, config.profile_velocity_rad_s);
    arm.set_profile(v, config.profile_accel_rad_s2)?;
    arm.set_torque(true)?;
    let report = arm.write_goals(joints)?;
    for (i, g) in report.joints.iter().enumerate() {
        if let Some(c) = g.clamped {
            eprintln!(
                "warning: joint{} goal {} rad is outside its limits; clamped to {} rad",
                i + 1,
                c.requested_rad,
                c.limit_rad
            );
        }
    }
    let target = [report.joints[0].angle_rad, report.joints[1].angle_rad];
    println!(
        "moving to η1 = {:.4} rad, η2 = {:.4} rad at {v:.2} rad/s",
        target[0], target[1]
    );
    let tolerance = 3.0 * xh430::RAD_PER_TICK;
    let start = Instant::now();
    let state = loop {
        let s = arm.read_state()?;
        s.check_hardware()?;
        let there = (0..2).all(|j| (s.joints[j].pos_rad - target[j]).abs() <= tolerance);
        if there {
            break s;
        }
        if start.elapsed().as_secs_f64() > wait_s {
            bail!(
                "arm did not arrive within {wait_s} s: at η1 = {:.4}, η2 = {:.4} rad",
                s.joints[0].pos_rad,
                s.joints[1].pos_rad
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    println!(
        "arrived in {:.2} s: η1 = {:.4} rad ({} ticks), η2 = {:.4} rad ({} ticks)",
        start.elapsed().as_secs_f64(),
        state.joints[0].pos_rad,
        state.joints[0].ticks,
        state.joints[1].pos_rad,
        state.joints[1].ticks
    );
    if release {
        arm.set_torque(false)?;
        println!("torque off");
    } else {
        println!("holding (torque on); `osprey arm move --release` to let go");
    }
    Ok(ExitCode::SUCCESS)
}
