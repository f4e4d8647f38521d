//! `--foxglove`: a WebSocket client speaking Foxglove's protocol
//! (`foxglove.sdk.v1`) to a live run and to a replay sees every run-log
//! channel advertised with its schema, subscribes, and gets messages that
//! validate against those schemas.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::path::Path;

use ata_common::runlog::{self, TOPICS};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

use crate::harness::{Proc, run, text, workspace_root};
use crate::runs::{LIMIT, ata, write_experiment};

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

/// The `ws://` address a coordinator or replay printed.
fn printed_url(proc: &mut Proc) -> String {
    proc.wait_for_output("open a connection to ws://", LIMIT);
    let out = proc.output();
    let at = out.find("ws://").unwrap();
    out[at..].split_whitespace().next().unwrap().to_owned()
}

/// A channel as the server advertised it.
#[derive(Debug)]
struct Advertised {
    topic: String,
    schema_name: String,
    schema: String,
}

/// Connects as Foxglove does, reads the server's hello and the channels
/// it advertises, and subscribes to every one (subscription id = channel
/// id).
fn connect_and_subscribe(url: &str) -> (Socket, BTreeMap<u64, Advertised>) {
    let mut request = url.into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut socket, response) = tungstenite::connect(request).unwrap();
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        "foxglove.sdk.v1"
    );
    if let MaybeTlsStream::Plain(tcp) = socket.get_mut() {
        tcp.set_read_timeout(Some(LIMIT)).unwrap();
    }
    let mut channels = BTreeMap::new();
    while channels.len() < TOPICS.len() {
        let Message::Text(json) = socket.read().unwrap() else {
            continue;
        };
        let msg: serde_json::Value = serde_json::from_str(&json).unwrap();
        if msg["op"] == "advertise" {
            for c in msg["channels"].as_array().unwrap() {
                assert_eq!(c["encoding"], "json", "{c}");
                assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
                channels.insert(
                    c["id"].as_u64().unwrap(),
                    Advertised {
                        topic: c["topic"].as_str().unwrap().to_owned(),
                        schema_name: c["schemaName"].as_str().unwrap().to_owned(),
                        schema: c["schema"].as_str().unwrap().to_owned(),
                    },
                );
            }
        }
    }
    // Every run-log topic, with the schema its MCAP segments carry.
    let mut seen: Vec<_> = channels.values().map(|c| c.topic.as_str()).collect();
    let mut expected: Vec<_> = TOPICS.iter().map(|t| t.name).collect();
    seen.sort();
    expected.sort();
    assert_eq!(seen, expected);
    for c in channels.values() {
        let topic = runlog::topic(&c.topic).unwrap();
        assert_eq!(
            (c.schema_name.as_str(), c.schema.as_str()),
            (topic.schema_name, topic.schema)
        );
    }
    let subscriptions: Vec<_> = channels
        .keys()
        .map(|id| serde_json::json!({"id": id, "channelId": id}))
        .collect();
    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
    socket
        .send(Message::Text(subscribe.to_string().into()))
        .unwrap();
    (socket, channels)
}

/// One message-data frame: (subscription id, log time, payload).
fn message_data(frame: &[u8]) -> Option<(u64, u64, &[u8])> {
    // Opcode 1, u32 subscription id, u64 timestamp, then the message.
    if frame.first() != Some(&1) || frame.len() < 13 {
        return None;
    }
    let id = u32::from_le_bytes(frame[1..5].try_into().unwrap());
    let time = u64::from_le_bytes(frame[5..13].try_into().unwrap());
    Some((u64::from(id), time, &frame[13..]))
}

/// Validates each (schema, message) pair with Python's `jsonschema`.
fn validate(dir: &Path, pairs: &[(String, Vec<u8>)]) {
    let mut files = Vec::new();
    for (i, (schema, message)) in pairs.iter().enumerate() {
        let s = dir.join(format!("schema-{i}.json"));
        let m = dir.join(format!("message-{i}.json"));
        std::fs::write(&s, schema).unwrap();
        std::fs::write(&m, message).unwrap();
        files.push(s);
        files.push(m);
    }
    let check = "import json, sys, jsonschema\n\
                 a = sys.argv[1:]\n\
                 for s, m in zip(a[::2], a[1::2]):\n\
                 \x20   jsonschema.validate(json.load(open(m)), json.load(open(s)))\n\
                 print('valid', len(a) // 2)\n";
    crate::runs::python(|cmd| {
        cmd.args(["-c", check]).args(&files);
    });
}

#[test]
fn a_replay_reaches_a_foxglove_client_whole_and_valid() {
    let log = workspace_root().join("docs/quick/log-000.mcap");
    let logged = ata_common::mcap_io::read_all(&log).unwrap();
    let mut expected = BTreeMap::<String, usize>::new();
    for m in &logged {
        *expected.entry(m.topic.clone()).or_default() += 1;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut replay = Proc::spawn(
        ata()
            .arg("replay")
            .arg(&log)
            .arg("--out")
            .arg(dir.path().join("report"))
            .args(["--foxglove", "127.0.0.1:0", "--speed", "0"]),
        dir.path().join("replay.log"),
    );
    let url = printed_url(&mut replay);
    let (mut socket, channels) = connect_and_subscribe(&url);
    // Until the replay closes the connection: every message, per topic.
    let mut received = BTreeMap::<String, usize>::new();
    let mut first = BTreeMap::<String, Vec<u8>>::new();
    let mut times = Vec::new();
    while let Ok(msg) = socket.read() {
        let Message::Binary(frame) = msg else {
            continue;
        };
        let (id, time, payload) = message_data(&frame).expect("a message-data frame");
        let topic = &channels[&id].topic;
        *received.entry(topic.clone()).or_default() += 1;
        first
            .entry(topic.clone())
            .or_insert_with(|| payload.to_vec());
        times.push(time);
    }
    assert!(replay.wait(LIMIT).success(), "{}", replay.output());
    assert_eq!(received, expected);
    // In log-time order, stamped with the log's times.
    assert!(times.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(
        times[0],
        logged.iter().map(|m| m.log_time_ns).min().unwrap()
    );
    let pairs: Vec<_> = first
        .iter()
        .map(|(topic, message)| {
            let schema = runlog::topic(topic).unwrap().schema;
            (schema.to_owned(), message.clone())
        })
        .collect();
    // The committed log's eight topics, its usage summary among them.
    assert_eq!(pairs.len(), 8, "every logged topic");
    validate(dir.path(), &pairs);
}

#[test]
fn a_running_coordinator_serves_its_log_live_to_foxglove() {
    let dir = tempfile::tempdir().unwrap();
    // Jobs long enough for a client to connect while they run.
    let exp = write_experiment(
        dir.path(),
        "name = \"fox\"\nseed = 0\n[synthetic]\nsources = 2\ntargets = 2\npretrain_ms = 1500\nfinetune_ms = 300\n",
    );
    let mut coordinator = Proc::spawn(
        ata()
            .arg("run")
            .arg(&exp)
            .args(["--local", "1", "--worker-threads", "1", "--run-id", "fox"])
            .args(["--foxglove", "127.0.0.1:0", "--out"])
            .arg(dir.path().join("runs")),
        dir.path().join("run.log"),
    );
    let url = printed_url(&mut coordinator);
    let (mut socket, channels) = connect_and_subscribe(&url);
    // Results as the jobs finish, each as the log writes it.
    let mut results = Vec::new();
    while let Ok(msg) = socket.read() {
        if let Message::Binary(frame) = msg {
            let (id, _, payload) = message_data(&frame).unwrap();
            if channels[&id].topic == "/job/result" {
                results.push(payload.to_vec());
            }
        }
    }
    assert!(
        coordinator.wait(LIMIT).success(),
        "{}",
        coordinator.output()
    );
    let log = crate::runs::read_log(&dir.path().join("runs/fox/log-000.mcap"));
    assert!(!results.is_empty());
    assert!(results.len() <= log.results.len());
    // Each is the logged result, byte for byte.
    let logged: Vec<Vec<u8>> =
        ata_common::mcap_io::read_all(&dir.path().join("runs/fox/log-000.mcap"))
            .unwrap()
            .into_iter()
            .filter(|m| m.topic == "/job/result")
            .map(|m| m.data)
            .collect();
    assert!(results.iter().all(|r| logged.contains(r)));
    let schema = runlog::JOB_RESULT.schema;
    validate(dir.path(), &[(schema.to_owned(), results[0].clone())]);
}

#[test]
fn a_foxglove_port_already_taken_is_refused_before_any_run_exists() {
    let dir = tempfile::tempdir().unwrap();
    let exp = write_experiment(
        dir.path(),
        "name = \"taken\"\nseed = 0\n[synthetic]\nsources = 1\ntargets = 1\npretrain_ms = 10\nfinetune_ms = 10\n",
    );
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = run(
        ata()
            .arg("run")
            .arg(&exp)
            .args([
                "--local",
                "1",
                "--run-id",
                "t",
                "--foxglove",
                &addr,
                "--out",
            ])
            .arg(dir.path().join("runs")),
        LIMIT,
    );
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("while starting the Foxglove server on") && err.contains(&addr),
        "{err}"
    );
    assert!(
        !dir.path().join("runs/t").exists(),
        "a refused run left its directory"
    );
    let out = run(
        ata()
            .arg("replay")
            .arg(workspace_root().join("docs/quick/log-000.mcap"))
            .arg("--out")
            .arg(dir.path().join("report"))
            .args(["--foxglove", "nowhere:port"]),
        LIMIT,
    );
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("give HOST:PORT"),
        "{}",
        text(&out.stderr)
    );
}
