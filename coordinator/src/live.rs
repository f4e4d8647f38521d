//! `--foxglove HOST:PORT`: the run log as it is written, on a Foxglove
//! WebSocket server (the official SDK's), for Foxglove's live connection.
//!
//! Every topic of the run log is advertised from the start, with the
//! same JSON schema as in the MCAP segments, so a layout made on a log
//! file (`deploy/foxglove-layout.json`) works on a live run and the
//! reverse. A client sees what is written after it subscribes; the
//! segments hold everything.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use ata_common::runlog::TOPICS;
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};

/// Messages queued per client before the oldest are dropped: a whole
/// small run's log (the README's main job logs about 4,000, most of them
/// rollout scenes that come in bursts of a few hundred), so that a replay
/// at full speed reaches a client whole.
const BACKLOG: usize = 1 << 15;

/// A running Foxglove WebSocket server with one channel per run-log topic.
pub struct LiveView {
    /// Held so that the server lives as long as the view.
    server: foxglove::WebSocketServerHandle,
    /// Held too: the server and the channels only refer to it weakly, and
    /// without it no client is ever told of a channel.
    _context: Arc<Context>,
    host: String,
    channels: BTreeMap<&'static str, Arc<RawChannel>>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("port", &self.server.port())
            .finish()
    }
}

/// `HOST:PORT`, the host defaulting to loopback when only `:PORT` or
/// `PORT` is given.
pub fn parse_addr(addr: &str) -> anyhow::Result<(String, u16)> {
    let (host, port) = match addr.rsplit_once(':') {
        Some((host, port)) => (host.trim_matches(['[', ']']), port),
        None => ("", addr),
    };
    let port: u16 = port
        .parse()
        .with_context(|| format!("--foxglove {addr:?}: give HOST:PORT, e.g. 127.0.0.1:8765"))?;
    let host = if host.is_empty() { "127.0.0.1" } else { host };
    Ok((host.to_owned(), port))
}

impl LiveView {
    /// Starts the server on `addr` (`HOST:PORT`; port 0 picks a free one)
    /// and advertises the run log's topics.
    pub async fn start(addr: &str, name: &str) -> anyhow::Result<Self> {
        let (host, port) = parse_addr(addr)?;
        // A context of its own: nothing else in the process logs into it.
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for topic in TOPICS {
            let channel = ChannelBuilder::new(topic.name)
                .message_encoding("json")
                .schema(Schema::new(
                    topic.schema_name,
                    "jsonschema",
                    topic.schema.as_bytes(),
                ))
                .context(&context)
                .build_raw()
                .with_context(|| format!("while advertising {}", topic.name))?;
            channels.insert(topic.name, channel);
        }
        let server = WebSocketServer::new()
            .name(name)
            .message_backlog_size(BACKLOG)
            .bind(host.clone(), port)
            .context(&context)
            .start()
            .await
            .with_context(|| format!("while starting the Foxglove server on {host}:{port}"))?;
        Ok(Self {
            server,
            _context: context,
            host,
            channels,
        })
    }

    /// Where Foxglove connects: `ws://HOST:PORT`.
    pub fn url(&self) -> String {
        let host = if self.host.contains(':') {
            format!("[{}]", self.host)
        } else {
            self.host.clone()
        };
        format!("ws://{host}:{}", self.server.port())
    }

    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// Sends one message (its JSON bytes) to the clients subscribed to
    /// `topic`, stamped with its log time. A topic outside the catalogue
    /// is skipped.
    pub fn publish(&self, topic: &str, log_time_ns: u64, data: &[u8]) {
        if let Some(channel) = self.channels.get(topic) {
            channel.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time_ns),
                },
            );
        }
    }

    /// Waits until a client has subscribed to a channel, then a moment
    /// more for the rest of its subscriptions; false after `timeout`.
    pub async fn wait_for_subscriber(&self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        while !self.channels.values().any(|c| c.has_sinks()) {
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // A client subscribes topic by topic, in separate messages.
        tokio::time::sleep(Duration::from_millis(300)).await;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ata_common::runlog::topic;

    #[test]
    fn addresses_parse_with_loopback_by_default() {
        assert_eq!(
            parse_addr("0.0.0.0:9000").unwrap(),
            ("0.0.0.0".into(), 9000)
        );
        assert_eq!(parse_addr(":8765").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_addr("8765").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_addr("[::1]:1").unwrap(), ("::1".into(), 1));
        let err = parse_addr("localhost:http").unwrap_err().to_string();
        assert!(err.contains("HOST:PORT"), "{err}");
    }

    #[test]
    fn the_catalogue_has_each_topic_once() {
        let names: std::collections::BTreeSet<_> = TOPICS.iter().map(|t| t.name).collect();
        assert_eq!(names.len(), TOPICS.len());
        assert_eq!(
            topic("/train/curve").map(|t| t.schema_name),
            Some("ata.CurvePoint")
        );
    }

    /// The panels of a layout's tree, leaves only.
    fn leaves(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(id) => out.push(id.clone()),
            serde_json::Value::Object(split) => {
                for side in ["first", "second"] {
                    leaves(&split[side], out);
                }
            }
            other => panic!("not a layout node: {other}"),
        }
    }

    #[test]
    fn the_shipped_layout_shows_run_log_topics_and_fields_only() {
        let layout: serde_json::Value =
            serde_json::from_str(include_str!("../../deploy/foxglove-layout.json")).unwrap();
        let mut panels = Vec::new();
        leaves(&layout["layout"], &mut panels);
        let configs = layout["configById"].as_object().unwrap();
        let mut configured: Vec<_> = configs.keys().cloned().collect();
        panels.sort();
        configured.sort();
        assert_eq!(
            panels, configured,
            "every panel placed, every placed panel configured"
        );
        // Each topic (and message field) a panel reads is the run log's.
        let mut read = Vec::new();
        for config in configs.values() {
            if let Some(t) = config["topicPath"].as_str() {
                read.push(t.to_owned());
            }
            for path in config["paths"].as_array().into_iter().flatten() {
                read.push(path["value"].as_str().unwrap().to_owned());
            }
            for t in config["topics"]
                .as_object()
                .into_iter()
                .flat_map(|t| t.keys())
            {
                read.push(t.clone());
            }
        }
        assert_eq!(read.len(), 5, "{read:?}");
        for path in read {
            let (name, field) = match path.split_once('.') {
                Some((name, field)) => (name, Some(field)),
                None => (path.as_str(), None),
            };
            let topic = topic(name).unwrap_or_else(|| panic!("{name} is not a run-log topic"));
            if let Some(field) = field {
                let schema: serde_json::Value = serde_json::from_str(topic.schema).unwrap();
                assert!(
                    schema["properties"].get(field).is_some(),
                    "{name} has no field {field}"
                );
            }
        }
    }
}
