//! Writing and reading JSON-encoded MCAP files: the one format ata stores.
//!
//! Every channel carries a JSON schema (`jsonschema` encoding), so the files
//! open in Foxglove and in the `mcap` Python package with no ata code.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// A topic of the catalogue: where a message goes and what shape it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// MCAP topic name, e.g. `/demo/step`.
    pub name: &'static str,
    /// Schema name, e.g. `ata.DemoStep` or `foxglove.SceneUpdate`.
    pub schema_name: &'static str,
    /// The JSON schema text of the message.
    pub schema: &'static str,
}

/// Failures of reading or writing an MCAP file.
#[derive(Debug, thiserror::Error)]
pub enum McapIoError {
    #[error("cannot create {path}")]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("MCAP error")]
    Mcap(#[from] mcap::McapError),
    #[error("cannot encode a message for {topic}")]
    Encode {
        topic: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("cannot decode message {sequence} on {topic}")]
    Decode {
        topic: String,
        sequence: u32,
        #[source]
        source: serde_json::Error,
    },
    #[error("message on {topic} has schema {found:?}, expected {expected}")]
    WrongSchema {
        topic: String,
        found: Option<String>,
        expected: &'static str,
    },
}

/// How a writer lays out its file.
#[derive(Debug, Clone, Copy)]
pub struct WriterParams {
    /// Chunk size in bytes: a crash loses at most the open chunk.
    pub chunk_size: u64,
}

impl Default for WriterParams {
    fn default() -> Self {
        // 64 KiB: a killed writer loses a few messages, not a thousand
        // (STACK-NOTES measured about 1,100 small messages lost with 1 MiB).
        Self {
            chunk_size: 64 * 1024,
        }
    }
}

/// An MCAP writer of JSON messages on catalogue topics.
pub struct JsonWriter<W: Write + Seek> {
    inner: mcap::Writer<W>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl<W: Write + Seek> std::fmt::Debug for JsonWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JsonWriter")
            .field("channels", &self.channels)
            .finish()
    }
}

impl JsonWriter<BufWriter<File>> {
    /// Creates `path` (truncating it) and writes an MCAP header.
    pub fn create(path: &Path, params: WriterParams) -> Result<Self, McapIoError> {
        let file = File::create(path).map_err(|source| McapIoError::Create {
            path: path.to_owned(),
            source,
        })?;
        Self::new(BufWriter::new(file), params)
    }
}

impl<W: Write + Seek> JsonWriter<W> {
    pub fn new(w: W, params: WriterParams) -> Result<Self, McapIoError> {
        let inner = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(Some(params.chunk_size))
            .profile("")
            .library(concat!("ata-", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        Ok(Self {
            inner,
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    /// Writes `message` on `topic` at `log_time_ns` (also its publish time).
    /// The channel and its schema are registered on first use.
    pub fn write<T: Serialize>(
        &mut self,
        topic: &Topic,
        log_time_ns: u64,
        message: &T,
    ) -> Result<(), McapIoError> {
        let data = encode(topic, message)?;
        self.write_encoded(topic, log_time_ns, &data)
    }

    /// Writes a message already encoded by [`encode`].
    pub fn write_encoded(
        &mut self,
        topic: &Topic,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapIoError> {
        let channel_id = match self.channels.get(topic.name) {
            Some(&id) => id,
            None => {
                let schema_id = self.inner.add_schema(
                    topic.schema_name,
                    "jsonschema",
                    topic.schema.as_bytes(),
                )?;
                let id = self
                    .inner
                    .add_channel(schema_id, topic.name, "json", &BTreeMap::new())?;
                self.channels.insert(topic.name, id);
                id
            }
        };
        self.sequence += 1;
        self.inner.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            data,
        )?;
        Ok(())
    }

    /// Closes the open chunk and hands everything written so far to the
    /// operating system: a crash of this process after `flush` loses none
    /// of it (the run log flushes before it acknowledges a result).
    pub fn flush(&mut self) -> Result<(), McapIoError> {
        self.inner.flush()?;
        Ok(())
    }

    /// Writes the summary and flushes. Must be called: the writer's `Drop`
    /// would swallow the error.
    pub fn finish(mut self) -> Result<W, McapIoError> {
        self.inner.finish()?;
        Ok(self.inner.into_inner())
    }
}

/// A message's bytes on `topic`: its JSON.
pub fn encode<T: Serialize>(topic: &Topic, message: &T) -> Result<Vec<u8>, McapIoError> {
    serde_json::to_vec(message).map_err(|source| McapIoError::Encode {
        topic: topic.name,
        source,
    })
}

/// One message as read back, with its topic and schema name.
#[derive(Debug, Clone)]
pub struct RawMessage {
    pub topic: String,
    pub schema_name: Option<String>,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

impl RawMessage {
    /// Decodes the JSON payload, checking the schema name against `topic`.
    pub fn decode<T: DeserializeOwned>(&self, topic: &Topic) -> Result<T, McapIoError> {
        if self.schema_name.as_deref() != Some(topic.schema_name) {
            return Err(McapIoError::WrongSchema {
                topic: self.topic.clone(),
                found: self.schema_name.clone(),
                expected: topic.schema_name,
            });
        }
        serde_json::from_slice(&self.data).map_err(|source| McapIoError::Decode {
            topic: self.topic.clone(),
            sequence: self.sequence,
            source,
        })
    }
}

/// Reads every message of a complete MCAP file, in file order.
pub fn read_all(path: &Path) -> Result<Vec<RawMessage>, McapIoError> {
    let bytes = std::fs::read(path).map_err(|source| McapIoError::Read {
        path: path.to_owned(),
        source,
    })?;
    read_bytes(&bytes)
}

/// Reads an MCAP file that a crashed writer may have cut short: every whole
/// message before the cut (so at least every chunk closed before it), and,
/// when it ended early, why.
pub fn read_salvaged(path: &Path) -> Result<(Vec<RawMessage>, Option<String>), McapIoError> {
    let bytes = std::fs::read(path).map_err(|source| McapIoError::Read {
        path: path.to_owned(),
        source,
    })?;
    let mut out = Vec::new();
    let stream = match mcap::MessageStream::new(&bytes) {
        Ok(stream) => stream,
        Err(err) => return Ok((out, Some(err.to_string()))),
    };
    for message in stream {
        match message {
            Ok(message) => out.push(RawMessage {
                topic: message.channel.topic.clone(),
                schema_name: message.channel.schema.as_ref().map(|s| s.name.clone()),
                sequence: message.sequence,
                log_time_ns: message.log_time,
                data: message.data.into_owned(),
            }),
            Err(err) => return Ok((out, Some(err.to_string()))),
        }
    }
    Ok((out, None))
}

/// Reads every message of a complete MCAP file held in memory.
pub fn read_bytes(bytes: &[u8]) -> Result<Vec<RawMessage>, McapIoError> {
    let mut out = Vec::new();
    for message in mcap::MessageStream::new(bytes)? {
        let message = message?;
        out.push(RawMessage {
            topic: message.channel.topic.clone(),
            schema_name: message.channel.schema.as_ref().map(|s| s.name.clone()),
            sequence: message.sequence,
            log_time_ns: message.log_time,
            data: message.data.into_owned(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOPIC: Topic = Topic {
        name: "/test/value",
        schema_name: "ata.TestValue",
        schema: r#"{"type":"object","properties":{"x":{"type":"number"}}}"#,
    };
    const OTHER: Topic = Topic {
        name: "/test/value",
        schema_name: "ata.Other",
        schema: "{}",
    };

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Value {
        x: f64,
    }

    #[test]
    fn round_trip_and_schema_check() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = JsonWriter::create(&path, WriterParams::default()).unwrap();
        for i in 0..100 {
            w.write(&TOPIC, i * 10, &Value { x: i as f64 * 0.1 })
                .unwrap();
        }
        w.finish().unwrap();
        let messages = read_all(&path).unwrap();
        assert_eq!(messages.len(), 100);
        assert_eq!(messages[7].log_time_ns, 70);
        let v: Value = messages[7].decode(&TOPIC).unwrap();
        assert_eq!(v, Value { x: 7.0 * 0.1 });
        assert!(matches!(
            messages[0].decode::<Value>(&OTHER),
            Err(McapIoError::WrongSchema { .. })
        ));
    }

    #[test]
    fn a_cut_short_file_reads_up_to_its_last_whole_chunk() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = JsonWriter::create(&path, WriterParams { chunk_size: 1024 }).unwrap();
        for i in 0..40 {
            w.write(&TOPIC, i, &Value { x: i as f64 }).unwrap();
            if i % 10 == 9 {
                // Closes the chunk, as the run log does after each result.
                w.flush().unwrap();
            }
        }
        w.finish().unwrap();
        let whole = std::fs::read(&path).unwrap();
        let (all, cut) = read_salvaged(&path).unwrap();
        assert_eq!((all.len(), cut), (40, None));
        // Cut anywhere in the last chunk: the first three chunks survive
        // whole, and what is read is always a prefix of what was written.
        for len in (whole.len() / 2..whole.len()).rev().step_by(7) {
            std::fs::write(&path, &whole[..len]).unwrap();
            let (messages, cut) = read_salvaged(&path).unwrap();
            assert!(cut.is_some(), "{len} bytes read as whole");
            let xs: Vec<f64> = messages
                .iter()
                .map(|m| m.decode::<Value>(&TOPIC).unwrap().x)
                .collect();
            let prefix: Vec<f64> = (0..xs.len()).map(|i| i as f64).collect();
            assert_eq!(xs, prefix, "{len} bytes");
            if xs.len() < 30 {
                break;
            }
        }
        std::fs::write(&path, &whole[..whole.len() - 30]).unwrap();
        let (messages, _) = read_salvaged(&path).unwrap();
        assert!(messages.len() >= 30, "{} of 40", messages.len());
        assert!(read_all(&path).is_err(), "the strict reader refuses it");
    }

    #[test]
    fn create_error_names_the_path() {
        let err = JsonWriter::create(
            Path::new("/nonexistent/dir/x.mcap"),
            WriterParams::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("/nonexistent/dir/x.mcap"), "{err}");
    }
}
