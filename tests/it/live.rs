//! Live telemetry and the 3-D scene through the real binary: `osprey sitl --live` serves the
//! flight over the Foxglove WebSocket protocol to a client that speaks it (subprotocol
//! `foxglove.sdk.v1`: `serverInfo`, `advertise`, `subscribe`, binary message data), which
//! receives every channel with exactly the messages the log holds; the log's `/tf` and
//! `/scene` decode against Foxglove's published protobuf schemas (python
//! `foxglove-schemas-protobuf`); a wider bind is warned about; a taken port is refused
//! before the flight.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-live-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn mcap_in(d: &Path) -> PathBuf {
    std::fs::read_dir(d)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap_or_else(|| panic!("no log in {}", d.display()))
}

/// Every message of the log: topic → (log time, payload), in file order.
fn log_messages(path: &Path) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        out.entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.data.to_vec()));
    }
    out
}

/// A Foxglove WebSocket client: connect, take the advertisements, subscribe to every
/// channel, and collect the messages until the server closes. topic → (time, payload).
fn watch(addr: SocketAddr, channels: usize) -> BTreeMap<String, Vec<(u64, Vec<u8>)>> {
    let mut req = format!("ws://{addr}").into_client_request().unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static("foxglove.sdk.v1"),
    );
    let (mut ws, resp) = tungstenite::connect(req).unwrap();
    assert_eq!(
        resp.headers().get("Sec-WebSocket-Protocol").unwrap(),
        "foxglove.sdk.v1"
    );
    let mut topics: BTreeMap<u64, String> = BTreeMap::new();
    let mut server_info = false;
    while topics.len() < channels {
        match ws.read().unwrap() {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                match v["op"].as_str() {
                    Some("serverInfo") => server_info = true,
                    Some("advertise") => {
                        for c in v["channels"].as_array().unwrap() {
                            topics.insert(
                                c["id"].as_u64().unwrap(),
                                c["topic"].as_str().unwrap().to_string(),
                            );
                        }
                    }
                    _ => {}
                }
            }
            other => panic!("before subscribing: unexpected {other:?}"),
        }
    }
    assert!(server_info, "no serverInfo before the advertisements");
    let subs: Vec<Value> = topics
        .keys()
        .map(|&id| serde_json::json!({"id": id, "channelId": id}))
        .collect();
    ws.send(Message::text(
        serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string(),
    ))
    .unwrap();
    let mut got: BTreeMap<String, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    loop {
        match ws.read() {
            Ok(Message::Binary(b)) => {
                // op 0x01 message data: subscription id u32, log time u64, payload.
                assert_eq!(b[0], 0x01, "binary opcode");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as u64;
                let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let topic = topics
                    .get(&sub)
                    .unwrap_or_else(|| panic!("subscription {sub}"));
                got.entry(topic.clone())
                    .or_default()
                    .push((t, b[13..].to_vec()));
            }
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(_) => {}
        }
    }
    got
}

/// `osprey sitl --json --scenario hover-payload-steps --live 127.0.0.1:0 --live-wait 60`
/// into `d`: the child, the address it serves on (from stderr), and a thread that collects
/// the rest of stderr.
fn spawn_live_sitl(
    d: &Path,
) -> (
    std::process::Child,
    SocketAddr,
    std::thread::JoinHandle<String>,
) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["sitl", "--json", "--scenario", "hover-payload-steps"])
        .args(["--live", "127.0.0.1:0", "--live-wait", "60"])
        .arg("--log-dir")
        .arg(d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The address (port 0: the system's choice) is on stderr; the rest of stderr is kept.
    let stderr = child.stderr.take().unwrap();
    let (addr_tx, addr_rx) = mpsc::channel();
    let err_thread = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(a) = line.strip_prefix("live: Foxglove WebSocket on ws://") {
                let _ = addr_tx.send(a.parse::<SocketAddr>().unwrap());
            }
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let addr = addr_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the live address on stderr");
    (child, addr, err_thread)
}

#[test]
fn a_foxglove_client_of_osprey_sitl_live_receives_every_channel_as_logged() {
    let d = dir("serve");
    let (child, addr, err_thread) = spawn_live_sitl(&d);
    // 12 JSON channels + /tf + /scene: the log's.
    let live = watch(addr, osprey::log::channels::CHANNELS.len() + 2);
    let out = child.wait_with_output().unwrap();
    let stderr = err_thread.join().unwrap();
    assert!(out.status.success(), "{stderr}");
    let card: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(card["crashed"], false, "{card}");
    let report = stderr
        .lines()
        .find(|l| l.starts_with("live: ") && l.contains("messages published"))
        .unwrap_or_else(|| panic!("no live report in\n{stderr}"));
    eprintln!("{report}");
    assert!(report.contains(" 0 dropped"), "{report}");
    assert!(
        report.contains("a client subscribed before the start"),
        "{report}"
    );

    let logged = log_messages(&mcap_in(&d));
    // Every channel the log has (the flight wrote all of them but the target's) came live,
    // with the same log times and bytes, in the same order: the log's sequence, cut at
    // most by the last instant of the flight.
    let mut checked = 0;
    for (topic, msgs) in &logged {
        if topic.starts_with("/sitl/") {
            continue; // the simulator's truth, added after the flight: not live
        }
        let got = live
            .get(topic)
            .unwrap_or_else(|| panic!("{topic}: nothing received live"));
        assert!(
            got.len() <= msgs.len() && got[..] == msgs[..got.len()],
            "{topic}: live messages are not the log's"
        );
        // Lockstep 54 s flight at 120 Hz: the tail the server may drop at its stop is a
        // few ticks (it lingers for the clients); allow one second of it.
        let missing = msgs.len() - got.len();
        assert!(
            missing <= 120,
            "{topic}: {} logged, {} live",
            msgs.len(),
            got.len()
        );
        checked += 1;
    }
    let n = |m: &BTreeMap<String, Vec<(u64, Vec<u8>)>>| -> usize {
        m.iter()
            .filter(|(t, _)| !t.starts_with("/sitl/"))
            .map(|(_, v)| v.len())
            .sum()
    };
    eprintln!("{} messages logged, {} received live", n(&logged), n(&live));
    for topic in [
        "/tf",
        "/scene",
        "/control/adaptive",
        "/arm/joints",
        "/events",
    ] {
        assert!(logged.contains_key(topic), "{topic} not in the log");
    }
    assert!(checked >= 12, "{checked} channels compared");
}

const PY_SCENE: &str = r#"
import json, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
out = {"tf": 0, "scene": 0, "children": [], "payload_t": [], "deleted_t": [], "entities": [],
       "schemas": {}}
children, entities = set(), set()
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    for schema, channel, message in r.iter_messages(topics=["/tf", "/scene"]):
        out["schemas"][channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
        t = message.log_time / 1e9
        out.setdefault("t0", t)
        if channel.topic == "/tf":
            m = FrameTransforms.FromString(message.data)
            out["tf"] += 1
            for tr in m.transforms:
                children.add(tr.parent_frame_id + ">" + tr.child_frame_id)
        else:
            m = SceneUpdate.FromString(message.data)
            out["scene"] += 1
            for e in m.entities:
                entities.add(e.id)
                if e.id == "payload":
                    out["payload_t"].append(t)
            for d in m.deletions:
                if d.id == "payload":
                    out["deleted_t"].append(t)
out["children"] = sorted(children)
out["entities"] = sorted(entities)
print(json.dumps(out))
"#;

#[test]
fn the_3d_topics_of_a_sitl_log_decode_against_the_foxglove_schemas() {
    let have = Command::new("python3")
        .args([
            "-c",
            "import mcap.reader, foxglove_schemas_protobuf.SceneUpdate_pb2",
        ])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        assert!(
            std::env::var("CI").is_err(),
            "python3 with mcap and foxglove-schemas-protobuf is required in CI"
        );
        eprintln!(
            "SKIPPED: python3 with `mcap` and `foxglove-schemas-protobuf` not found \
             (pip install mcap foxglove-schemas-protobuf)"
        );
        return;
    }
    let d = dir("scene");
    let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["sitl", "--json", "--scenario", "hover-payload-steps"])
        .arg("--log-dir")
        .arg(&d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let path = mcap_in(&d);
    let py = Command::new("python3")
        .args(["-c", PY_SCENE])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let v: Value = serde_json::from_slice(&py.stdout).unwrap();
    let data = osprey::log::reader::read_file(&path).unwrap();
    let ticks = data.count("/timing");
    // One FrameTransforms per tick; a scene update about once a second of the 54 s flight.
    assert_eq!(v["tf"].as_u64().unwrap(), ticks);
    let scenes = v["scene"].as_u64().unwrap();
    assert!((50..=80).contains(&scenes), "{scenes} scene updates");
    assert_eq!(
        v["schemas"]["/tf"],
        serde_json::json!(["foxglove.FrameTransforms", "protobuf", "protobuf"])
    );
    assert_eq!(v["schemas"]["/scene"][0], "foxglove.SceneUpdate");
    for edge in [
        "world>base",
        "base>link1",
        "link1>link2",
        "link2>end_effector",
        "world>reference",
        "world>setpoint",
    ] {
        assert!(
            v["children"].as_array().unwrap().iter().any(|c| c == edge),
            "{edge} missing from {}",
            v["children"]
        );
    }
    for id in [
        "vehicle",
        "link1",
        "link2",
        "end_effector",
        "payload",
        "paths",
        "geofence",
    ] {
        assert!(
            v["entities"].as_array().unwrap().iter().any(|e| e == id),
            "entity {id} missing from {}",
            v["entities"]
        );
    }
    // The payload shows from its first pick (t = 10 s of the scenario, a few seconds of
    // preflight after the log opens) and is deleted again at its drop.
    let times = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_f64)
            .collect()
    };
    let t0 = v["t0"].as_f64().unwrap();
    let held = times("payload_t")[0] - t0;
    assert!(
        (9.0..20.0).contains(&held),
        "payload first shown at {held:.2} s"
    );
    assert!(
        times("deleted_t").iter().any(|&t| t - t0 > held + 1.0),
        "the payload is never dropped after its pick at {held:.2} s"
    );
}

#[test]
fn a_wider_bind_is_warned_about_and_a_taken_port_refuses_the_flight() {
    let taken = TcpListener::bind("0.0.0.0:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let d = dir("taken");
    let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["sitl", "--scenario", "hover-payload-steps"])
        .args(["--live", &format!("0.0.0.0:{port}")])
        .arg("--log-dir")
        .arg(&d)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "warning: live telemetry bound to 0.0.0.0:{port} (not loopback)"
        )),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!("cannot serve on 0.0.0.0:{port}")),
        "{stderr}"
    );
    // Refused before the flight: nothing flew.
    assert!(!stderr.contains("wire: "), "{stderr}");
    drop(taken);
}

/// The schema of `field` (dotted path) in `schema`, if the path exists.
fn field_schema<'a>(schema: &'a Value, path: &[&str]) -> Option<&'a Value> {
    path.iter()
        .try_fold(schema, |s, k| s.get("properties").and_then(|p| p.get(*k)))
}

/// Panels of a layout tree (leaves are panel ids).
fn panels(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(o) => {
            for k in ["first", "second"] {
                if let Some(n) = o.get(k) {
                    panels(n, out);
                }
            }
        }
        _ => panic!("layout node {node}"),
    }
}

#[test]
fn the_foxglove_layout_shows_only_what_the_log_has() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove/osprey.json");
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let by_id = v["configById"].as_object().unwrap();
    let mut laid = Vec::new();
    panels(&v["layout"], &mut laid);
    laid.sort();
    let mut configured: Vec<String> = by_id.keys().cloned().collect();
    configured.sort();
    assert_eq!(laid, configured, "panels laid out vs configured");
    let kinds: Vec<&str> = laid.iter().filter_map(|p| p.split('!').next()).collect();
    for k in ["3D", "Plot", "Log"] {
        assert!(kinds.contains(&k), "no {k} panel");
    }
    // Every plotted path is a field of a logged channel's schema.
    use osprey::log::channels::CHANNELS;
    let mut paths = 0;
    for (id, cfg) in by_id {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            let ch = CHANNELS
                .iter()
                .find(|c| c.topic == topic)
                .unwrap_or_else(|| panic!("{id}: {topic} is not a log channel"));
            let fields: Vec<&str> = field.split('.').collect();
            assert!(
                field_schema(&ch.json_schema(), &fields).is_some(),
                "{id}: {value} is not in {}'s schema",
                ch.schema_name
            );
            paths += 1;
        }
        if let Some(t) = cfg["topicToRender"].as_str() {
            assert!(CHANNELS.iter().any(|c| c.topic == t), "{id}: {t}");
        }
        for t in cfg["topics"]
            .as_object()
            .into_iter()
            .flatten()
            .map(|(t, _)| t)
        {
            assert!(
                CHANNELS.iter().any(|c| c.topic == t)
                    || [
                        osprey::log::scene::TOPIC_TF,
                        osprey::log::scene::TOPIC_SCENE
                    ]
                    .contains(&t.as_str()),
                "{id}: {t}"
            );
        }
    }
    assert!(paths >= 12, "{paths} plotted paths");
}

#[test]
fn osprey_live_watch_counts_what_the_flight_logged() {
    let d = dir("watch");
    let (child, addr, err_thread) = spawn_live_sitl(&d);
    let addr = addr.to_string();
    let watch = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["live", "watch", &addr, "--quiet"])
        .output()
        .unwrap();
    assert!(child.wait_with_output().unwrap().status.success());
    let _ = err_thread.join();
    let out = String::from_utf8_lossy(&watch.stdout);
    assert!(watch.status.success(), "{out}");
    assert!(out.starts_with("server closed after"), "{out}");
    let logged = log_messages(&mcap_in(&d));
    for (topic, msgs) in logged.iter().filter(|(t, _)| !t.starts_with("/sitl/")) {
        let line = out
            .lines()
            .find(|l| l.split_whitespace().next() == Some(topic.as_str()))
            .unwrap_or_else(|| panic!("{topic} not in\n{out}"));
        let n: usize = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(
            n <= msgs.len() && msgs.len() - n <= 120,
            "{topic}: {n} watched, {} logged",
            msgs.len()
        );
    }
}
