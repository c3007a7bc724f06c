//! The files in `hw/` a lab installs on the real vehicle: the autopilot parameter files, the
//! udev rules and the systemd unit are parsed as their consumers parse them, and the values
//! the companion relies on are checked against the companion's own code, the binary's command
//! line and `hw/f450-xh430.toml` (device names, rates, group, limits).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use osprey::config::Config;
use osprey::io::mavlink::Endpoint;
use osprey::io::mavlink::link::GUID_OPTIONS_THRUST;

fn hw(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("hw").join(name)
}

fn read(name: &str) -> String {
    std::fs::read_to_string(hw(name)).unwrap_or_else(|e| panic!("hw/{name}: {e}"))
}

/// Name → value, refusing a repeated name (the later line would silently win on load).
fn insert(map: &mut BTreeMap<String, f64>, file: &str, line: usize, name: &str, value: f64) {
    assert!(
        name.chars()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
            && name.len() <= 16,
        "{file}:{line}: {name:?} is not a parameter name (A-Z, 0-9, _; at most 16)"
    );
    assert!(
        map.insert(name.to_owned(), value).is_none(),
        "{file}:{line}: {name} set twice"
    );
}

/// QGroundControl's `.params`: `vehicle<TAB>component<TAB>name<TAB>value<TAB>type`, type 6
/// (int32) or 9 (float), `#` lines are comments.
fn px4_params() -> BTreeMap<String, f64> {
    let mut map = BTreeMap::new();
    for (i, line) in read("px4-params.params").lines().enumerate() {
        let n = i + 1;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split('\t').collect();
        assert_eq!(
            f.len(),
            5,
            "px4-params.params:{n}: want 5 tab-separated fields: {line:?}"
        );
        assert_eq!(
            (f[0], f[1]),
            ("1", "1"),
            "px4-params.params:{n}: vehicle 1, component 1"
        );
        let value: f64 = match f[4] {
            "6" => f[3]
                .parse::<i32>()
                .map(f64::from)
                .unwrap_or_else(|_| panic!("px4-params.params:{n}: {} is not an int32", f[3])),
            "9" => f[3]
                .parse::<f32>()
                .map(f64::from)
                .unwrap_or_else(|_| panic!("px4-params.params:{n}: {} is not a float", f[3])),
            t => panic!("px4-params.params:{n}: type {t} (want 6 or 9)"),
        };
        insert(&mut map, "px4-params.params", n, f[2], value);
    }
    map
}

/// ArduPilot `.parm` as MAVProxy loads it: `NAME VALUE` (space, tab or comma), nothing else on
/// the line; `#` lines are comments.
fn ardupilot_params() -> BTreeMap<String, f64> {
    let mut map = BTreeMap::new();
    for (i, line) in read("ardupilot.parm").lines().enumerate() {
        let n = i + 1;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        assert_eq!(
            f.len(),
            2,
            "ardupilot.parm:{n}: want NAME VALUE only: {line:?}"
        );
        let value: f64 = f[1]
            .parse()
            .unwrap_or_else(|_| panic!("ardupilot.parm:{n}: {} is not a number", f[1]));
        insert(&mut map, "ardupilot.parm", n, f[0], value);
    }
    map
}

fn get(map: &BTreeMap<String, f64>, name: &str) -> f64 {
    *map.get(name).unwrap_or_else(|| panic!("{name} is not set"))
}

fn int(map: &BTreeMap<String, f64>, name: &str) -> i64 {
    let v = get(map, name);
    assert_eq!(v.fract(), 0.0, "{name} = {v} is not an integer");
    v as i64
}

/// The companion's autopilot serial rate, from `hw/f450-xh430.toml`.
fn companion_baud() -> u32 {
    let config = Config::load(&hw("f450-xh430.toml")).unwrap();
    match Endpoint::parse(&config.autopilot.connection).unwrap() {
        Endpoint::Serial { baud, .. } => baud,
        other => panic!("hw config's autopilot link is not serial: {other:?}"),
    }
}

#[test]
fn px4_fuses_the_mocap_pose_and_talks_to_the_companion_at_its_rate() {
    let p = px4_params();
    let ev = int(&p, "EKF2_EV_CTRL");
    // Bits 0, 1, 3: horizontal position, vertical position, yaw — what a pose gives.
    for (bit, what) in [
        (0, "horizontal position"),
        (1, "vertical position"),
        (3, "yaw"),
    ] {
        assert!(
            ev & (1 << bit) != 0,
            "EKF2_EV_CTRL = {ev} does not fuse {what}"
        );
    }
    // Bit 2 (velocity) off: Osprey's ODOMETRY carries NaN velocity.
    assert_eq!(
        ev & (1 << 2),
        0,
        "EKF2_EV_CTRL = {ev} asks for vision velocity"
    );
    assert_eq!(int(&p, "EKF2_HGT_REF"), 3, "height from vision");
    let delay_ms = get(&p, "EKF2_EV_DELAY");
    assert!(
        (0.0..=50.0).contains(&delay_ms),
        "EKF2_EV_DELAY = {delay_ms} ms"
    );
    assert_eq!(int(&p, "EKF2_GPS_CTRL"), 0, "no GPS indoors");

    assert_eq!(
        int(&p, "MAV_1_CONFIG"),
        102,
        "MAVLink instance 1 on TELEM 2"
    );
    assert_eq!(int(&p, "MAV_1_MODE"), 2, "Onboard profile");
    assert_eq!(int(&p, "SER_TEL2_BAUD"), i64::from(companion_baud()));

    // Offboard loss: at least 10 setpoint periods at 50 Hz, at most PX4's default.
    let loss = get(&p, "COM_OF_LOSS_T");
    assert!(
        (0.2..=osprey::io::mavlink::link::PX4_DEFAULT_OFFBOARD_LOSS_S).contains(&loss),
        "COM_OF_LOSS_T = {loss} s"
    );
    // Longer than the slowest stream PX4 accepts for OFFBOARD (2 Hz): one late setpoint at
    // that rate is not a loss.
    assert!(loss > 1.0 / osprey::io::mavlink::link::MIN_SETPOINT_RATE_HZ - 1e-9);
    let action = int(&p, "COM_OBL_RC_ACT");
    assert!((0..=7).contains(&action), "COM_OBL_RC_ACT = {action}");
}

#[test]
fn ardupilot_reads_thrust_as_thrust_and_navigates_on_the_mocap() {
    let p = ardupilot_params();
    let guid = int(&p, "GUID_OPTIONS");
    assert_ne!(
        guid & GUID_OPTIONS_THRUST,
        0,
        "GUID_OPTIONS = {guid}: bit 3 clear, thrust would be a climb rate"
    );
    let timeout = get(&p, "GUID_TIMEOUT");
    assert!((0.1..=3.0).contains(&timeout), "GUID_TIMEOUT = {timeout} s");
    // Osprey's thrust is the whole thrust: no 1/cos(tilt) boost on top.
    assert_eq!(int(&p, "ATC_ANGLE_BOOST"), 0);

    assert_eq!(int(&p, "AHRS_EKF_TYPE"), 3);
    assert_eq!(int(&p, "EK3_ENABLE"), 1);
    assert_eq!(int(&p, "VISO_TYPE"), 1, "external navigation over MAVLink");
    for src in ["EK3_SRC1_POSXY", "EK3_SRC1_POSZ", "EK3_SRC1_YAW"] {
        assert_eq!(int(&p, src), 6, "{src}: ExternalNav");
    }
    // VISION_POSITION_ESTIMATE has no velocity: none to fuse.
    for src in ["EK3_SRC1_VELXY", "EK3_SRC1_VELZ"] {
        assert_eq!(
            int(&p, src),
            0,
            "{src}: Osprey sends no external-nav velocity"
        );
    }
    assert_eq!(int(&p, "GPS_TYPE"), 0);
    assert_eq!(
        int(&p, "COMPASS_USE"),
        0,
        "yaw from the mocap, not the compass"
    );

    assert_eq!(int(&p, "SERIAL2_PROTOCOL"), 2, "MAVLink 2 on TELEM2");
    // ArduPilot's SERIALn_BAUD codes: the rate in kbaud, except that 921 means 921600 (and
    // 57 / 111 / 115 / 230 / 460 / 500 / 1500 follow the same pattern).
    let code = int(&p, "SERIAL2_BAUD");
    let baud = match code {
        57 => 57_600,
        111 => 111_100,
        115 => 115_200,
        230 => 230_400,
        460 => 460_800,
        921 => 921_600,
        n => n * 1000,
    };
    assert_eq!(baud, i64::from(companion_baud()), "SERIAL2_BAUD = {code}");
}

/// One udev rule: its `KEY{attr}`, operator and value triples.
type Rule = Vec<(String, String, String)>;

/// Every rule of `hw/99-osprey.rules`, parsed as udev reads them: one rule per non-comment
/// line, `KEY[{attr}]OP"value"` items separated by ", ".
fn udev_rules() -> Vec<Rule> {
    let text = read("99-osprey.rules");
    let mut rules = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut rule = Vec::new();
        for item in line.split(", ") {
            let op_at = item
                .find(['=', '+', '!', ':'])
                .unwrap_or_else(|| panic!("line {}: no operator in {item:?}", n + 1));
            let (key, rest) = item.split_at(op_at);
            let op_len = rest
                .find('"')
                .unwrap_or_else(|| panic!("line {}: unquoted value in {item:?}", n + 1));
            let (op, value) = rest.split_at(op_len);
            assert!(
                ["==", "!=", "=", "+=", ":="].contains(&op),
                "line {}: operator {op:?} in {item:?}",
                n + 1
            );
            assert!(value.len() >= 2 && value.ends_with('"'), "value {value:?}");
            rule.push((
                key.to_owned(),
                op.to_owned(),
                value[1..value.len() - 1].to_owned(),
            ));
        }
        rules.push(rule);
    }
    rules
}

fn has(rule: &Rule, key: &str, op: &str, value: &str) -> bool {
    rule.iter()
        .any(|(k, o, v)| k == key && o == op && v == value)
}

/// The rule that creates `/dev/<name>`.
fn rule_naming<'a>(rules: &'a [Rule], name: &str) -> &'a Rule {
    let found: Vec<&Rule> = rules
        .iter()
        .filter(|r| has(r, "SYMLINK", "+=", name))
        .collect();
    assert_eq!(found.len(), 1, "one rule names /dev/{name}: {rules:?}");
    found[0]
}

fn value<'a>(rule: &'a Rule, key: &str) -> Option<&'a str> {
    rule.iter()
        .find(|(k, o, _)| k == key && o == "==")
        .map(|(_, _, v)| v.as_str())
}

/// The serial device of `autopilot.connection`.
fn autopilot_device(config: &Config) -> String {
    match Endpoint::parse(&config.autopilot.connection).unwrap() {
        Endpoint::Serial { device, .. } => device,
        other => panic!("hw config's autopilot link is not serial: {other:?}"),
    }
}

#[test]
fn udev_names_the_u2d2_dynamixel_and_sets_a_1_ms_latency_timer() {
    let rules = udev_rules();
    let rule = rule_naming(&rules, "dynamixel");
    // Matches the U2D2's FTDI FT232H on its tty device (where the port's attributes exist).
    assert!(has(rule, "ACTION", "==", "add"));
    assert!(has(rule, "SUBSYSTEM", "==", "tty"));
    assert!(has(rule, "ATTRS{idVendor}", "==", "0403"));
    assert!(has(rule, "ATTRS{idProduct}", "==", "6014"));
    // Assigns (=, not ==) the latency timer of the usb-serial port, the tty's parent.
    assert!(
        has(rule, "ATTR{device/latency_timer}", "=", "1"),
        "{rule:?}"
    );
    assert!(has(rule, "ENV{ID_MM_DEVICE_IGNORE}", "=", "1"));
    // The companion's config opens the name the rule creates.
    let config = Config::load(&hw("f450-xh430.toml")).unwrap();
    assert_eq!(config.arm.port, "/dev/dynamixel");
}

#[test]
fn udev_names_the_telem2_link_pixhawk_and_the_config_and_params_agree() {
    let rules = udev_rules();
    let pixhawk = rule_naming(&rules, "pixhawk");
    let dynamixel = rule_naming(&rules, "dynamixel");
    assert!(has(pixhawk, "SUBSYSTEM", "==", "tty"));
    // The two adapters can never get each other's name: they match different USB ids.
    let id = |r: &Rule| {
        (
            value(r, "ATTRS{idVendor}").map(str::to_owned),
            value(r, "ATTRS{idProduct}").map(str::to_owned),
        )
    };
    assert!(id(pixhawk).1.is_some(), "the pixhawk rule matches a USB id");
    assert_ne!(id(pixhawk), id(dynamixel));
    // The companion opens /dev/pixhawk, at the rate both parameter files give TELEM2 (checked
    // in the parameter tests above through companion_baud()); the files name the same device.
    let config = Config::load(&hw("f450-xh430.toml")).unwrap();
    assert_eq!(autopilot_device(&config), "/dev/pixhawk");
    assert!(
        !config.autopilot.connection.contains("ttyACM"),
        "ttyACM is the Pixhawk's USB port, a different MAVLink instance from TELEM2"
    );
    for file in ["px4-params.params", "ardupilot.parm"] {
        assert!(
            read(file).contains("serial:/dev/pixhawk:921600"),
            "{file} documents the companion's end of TELEM2"
        );
    }
    assert_eq!(companion_baud(), 921_600);
    // Both devices belong to one group, which the systemd unit's user joins.
    let groups: Vec<&str> = rules
        .iter()
        .flat_map(|r| r.iter())
        .filter(|(k, o, _)| k == "GROUP" && o == "=")
        .map(|(_, _, v)| v.as_str())
        .collect();
    assert_eq!(groups, ["dialout", "dialout"]);
}

/// `[Section]` → key → values (a key may repeat, as systemd allows), `#`/`;` comments.
fn systemd_unit() -> BTreeMap<String, BTreeMap<String, Vec<String>>> {
    let text = read("osprey@.service");
    let mut out: BTreeMap<String, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    let mut section: Option<String> = None;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        assert!(
            !line.ends_with('\\'),
            "line {}: no continuation lines",
            n + 1
        );
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            assert!(
                ["Unit", "Service", "Install"].contains(&name),
                "line {}: section [{name}]",
                n + 1
            );
            section = Some(name.to_owned());
            out.entry(name.to_owned()).or_default();
            continue;
        }
        let sec = section
            .clone()
            .unwrap_or_else(|| panic!("line {}: a key before any section", n + 1));
        let (k, v) = line
            .split_once('=')
            .unwrap_or_else(|| panic!("line {}: not KEY=VALUE: {line:?}", n + 1));
        out.entry(sec)
            .or_default()
            .entry(k.trim().to_owned())
            .or_default()
            .push(v.trim().to_owned());
    }
    out
}

fn one<'a>(
    unit: &'a BTreeMap<String, BTreeMap<String, Vec<String>>>,
    section: &str,
    key: &str,
) -> &'a str {
    let v = unit
        .get(section)
        .and_then(|s| s.get(key))
        .unwrap_or_else(|| panic!("[{section}] {key} is not set"));
    assert_eq!(v.len(), 1, "[{section}] {key} set {} times", v.len());
    &v[0]
}

#[test]
fn the_systemd_unit_never_restarts_or_starts_at_boot_and_flies_the_configured_files() {
    let unit = systemd_unit();
    // One start is one flight (hw/osprey@.service says why).
    assert_eq!(one(&unit, "Service", "Restart"), "no");
    assert!(
        !unit.contains_key("Install"),
        "no [Install]: `systemctl enable` must not make power-on fly"
    );
    // SIGTERM is what `osprey fly` answers with a landing, and it gets time to land.
    assert_eq!(one(&unit, "Service", "KillSignal"), "SIGTERM");
    let stop: f64 = one(&unit, "Service", "TimeoutStopSec").parse().unwrap();
    assert!(stop >= 30.0, "TimeoutStopSec = {stop}");

    let exec: Vec<&str> = one(&unit, "Service", "ExecStart").split(' ').collect();
    assert!(exec[0].starts_with('/') && exec[0].ends_with("/osprey"));
    assert_eq!(exec[1], "fly");
    let arg = |flag: &str| {
        let i = exec
            .iter()
            .position(|a| *a == flag)
            .unwrap_or_else(|| panic!("ExecStart has no {flag}"));
        exec[i + 1]
    };
    assert!(
        arg("--mission").contains("%i"),
        "the instance names the mission"
    );
    assert!(arg("--config").starts_with("/etc/osprey/"));
    // The log directory is the one path the sandbox leaves writable.
    let writable = one(&unit, "Service", "ReadWritePaths");
    assert!(
        arg("--log-dir").starts_with(writable),
        "--log-dir {} outside ReadWritePaths {writable}",
        arg("--log-dir")
    );
    // The limits permit what --realtime-priority asks for.
    let prio: i64 = arg("--realtime-priority").parse().unwrap();
    let limit: i64 = one(&unit, "Service", "LimitRTPRIO").parse().unwrap();
    assert!(
        (1..=99).contains(&prio) && prio <= limit,
        "{prio} > {limit}"
    );
    assert_eq!(one(&unit, "Service", "LimitMEMLOCK"), "infinity");

    // The devices are the udev rules' names and group.
    let rules = udev_rules();
    for name in ["pixhawk", "dynamixel"] {
        rule_naming(&rules, name);
        let device_unit = format!("dev-{name}.device");
        for key in ["Requires", "After"] {
            assert!(
                one(&unit, "Unit", key).split(' ').any(|u| u == device_unit),
                "[Unit] {key} lacks {device_unit}"
            );
        }
    }
    assert_eq!(one(&unit, "Service", "SupplementaryGroups"), "dialout");
    // ONNX Runtime: the library file the pinned wheel contains.
    let env = one(&unit, "Service", "Environment");
    let path = env
        .strip_prefix("ORT_DYLIB_PATH=")
        .unwrap_or_else(|| panic!("Environment={env}"));
    assert!(path.ends_with(&osprey::arm::ort_runtime::library_file_name()));
}

/// The unit's command line is one the binary accepts (clap refuses unknown flags with
/// "unexpected argument"; here it gets as far as reading the missing config).
#[test]
fn the_systemd_units_command_line_parses() {
    let unit = systemd_unit();
    let exec = one(&unit, "Service", "ExecStart").replace("%i", "hover");
    let args: Vec<&str> = exec.split(' ').skip(1).collect();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(&args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("unexpected argument"), "{err}");
    assert!(err.contains("/etc/osprey/vehicle.toml"), "{err}");
    assert_eq!(out.status.code(), Some(2), "{err}");
}
