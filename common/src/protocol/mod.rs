//! The bus protocol between the coordinator and its workers.
//!
//! Pull-based leasing over zenoh (DESIGN.md, "Bus protocol"): a worker asks
//! the coordinator's lease queryable for work with a [`Hello`], runs the job
//! it gets, publishes [`Progress`], and delivers a [`Report`] as a query that
//! the coordinator answers only once the result is in the run log. Artifacts
//! move as chunked queries. Every key is built in [`keys`]; every message is
//! encoded and decoded here, by [`encode`] and [`decode`], and carries
//! [`PROTOCOL_VERSION`].
//!
//! ```
//! use ata_common::protocol::{decode, encode, coordinator_to_worker::LeaseReply};
//! let bytes = encode(&LeaseReply::Done, &[]);
//! let (reply, tail): (LeaseReply, _) = decode(&bytes).unwrap();
//! assert!(matches!(reply, LeaseReply::Done) && tail.is_empty());
//! ```

pub mod coordinator_to_worker;
pub mod jobs;
pub mod keys;
pub mod worker_to_coordinator;

pub use coordinator_to_worker::{FetchReply, LeaseReply, ReportAck, UploadAck};
pub use jobs::{ArtifactRef, Backend, FailureKind, JobFailure, JobOutput, JobSpec, Outcome};
pub use worker_to_coordinator::{Fetch, Hello, Progress, Report, StatusQuery, Upload};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Version of the messages below. Bump it on any change a peer of the old
/// version could misread; peers of different versions refuse each other.
pub const PROTOCOL_VERSION: u32 = 7;

/// Artifacts larger than this travel in several queries: a zenoh query of
/// many MiB would hold the link's queue for the whole transfer.
pub const CHUNK_BYTES: usize = 4 * 1024 * 1024;

/// The largest message either side reads: a chunk with room for its
/// header, or a report whose job log is clipped to [`MAX_JOB_LOG_BYTES`].
/// [`decode`] refuses anything longer, and the bus drops messages of more
/// than twice this before they are assembled ([`crate::bus`]).
pub const MAX_MESSAGE_BYTES: usize = CHUNK_BYTES + 1024 * 1024;

/// What a report carries of its job's log: the end, where the error is.
pub const MAX_JOB_LOG_BYTES: usize = 512 * 1024;

/// `log` cut to its last [`MAX_JOB_LOG_BYTES`] (at a character boundary),
/// with a first line that says how much was cut.
pub fn clip_job_log(log: String) -> String {
    if log.len() <= MAX_JOB_LOG_BYTES {
        return log;
    }
    let mut start = log.len() - MAX_JOB_LOG_BYTES;
    while !log.is_char_boundary(start) {
        start += 1;
    }
    format!(
        "[the first {start} bytes of this job's log were cut: a report carries its last {MAX_JOB_LOG_BYTES}]\n{}",
        &log[start..]
    )
}

/// Why a message could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("message too short ({len} bytes) for its {needed}-byte header")]
    Truncated { len: usize, needed: usize },
    #[error("message of {len} bytes is over the protocol's limit of {limit}")]
    Oversized { len: usize, limit: usize },
    #[error("peer speaks protocol version {theirs}, this build speaks {ours}")]
    Version { ours: u32, theirs: u32 },
    #[error("cannot decode a {what} message")]
    Json {
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
}

#[derive(Serialize)]
struct EnvelopeOut<'a, T> {
    protocol: u32,
    body: &'a T,
}

#[derive(serde::Deserialize)]
struct Head {
    protocol: u32,
}

#[derive(serde::Deserialize)]
struct EnvelopeIn<T> {
    body: T,
}

/// Encodes `message` with this build's protocol version, followed by the
/// raw `tail` bytes (an artifact chunk; empty for every other message).
///
/// Layout: `u32` little-endian length of the JSON envelope, the envelope
/// `{"protocol": V, "body": ...}`, then the tail.
pub fn encode<T: Serialize>(message: &T, tail: &[u8]) -> Vec<u8> {
    encode_as(PROTOCOL_VERSION, message, tail)
}

/// [`encode`] with another version number: for tests of the refusal path.
pub fn encode_as<T: Serialize>(version: u32, message: &T, tail: &[u8]) -> Vec<u8> {
    let envelope = EnvelopeOut {
        protocol: version,
        body: message,
    };
    // Every message is a plain data struct with string keys, which
    // serde_json cannot fail to write: a failure is a bug in a message
    // type, not a condition to send an empty envelope for.
    #[expect(
        clippy::expect_used,
        reason = "serde_json fails only on non-string map keys, which no message has"
    )]
    let json = serde_json::to_vec(&envelope).expect("a protocol message serialises to JSON");
    let mut out = Vec::with_capacity(4 + json.len() + tail.len());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(tail);
    out
}

/// The protocol version a message was written with, without decoding it.
pub fn version_of(bytes: &[u8]) -> Result<u32, ProtocolError> {
    let json = envelope_json(bytes)?;
    let head: Head = serde_json::from_slice(json).map_err(|source| ProtocolError::Json {
        what: "envelope",
        source,
    })?;
    Ok(head.protocol)
}

/// Decodes a message of this build's version and returns it with its tail.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<(T, &[u8]), ProtocolError> {
    decode_as(PROTOCOL_VERSION, bytes)
}

/// [`decode`] for a peer that speaks `version`.
pub fn decode_as<T: DeserializeOwned>(
    version: u32,
    bytes: &[u8],
) -> Result<(T, &[u8]), ProtocolError> {
    let theirs = version_of(bytes)?;
    if theirs != version {
        return Err(ProtocolError::Version {
            ours: version,
            theirs,
        });
    }
    let json = envelope_json(bytes)?;
    let envelope: EnvelopeIn<T> =
        serde_json::from_slice(json).map_err(|source| ProtocolError::Json {
            what: std::any::type_name::<T>()
                .rsplit("::")
                .next()
                .unwrap_or("protocol"),
            source,
        })?;
    Ok((envelope.body, &bytes[4 + json.len()..]))
}

fn envelope_json(bytes: &[u8]) -> Result<&[u8], ProtocolError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(ProtocolError::Oversized {
            len: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    let Some(len) = bytes.get(..4) else {
        return Err(ProtocolError::Truncated {
            len: bytes.len(),
            needed: 4,
        });
    };
    let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
    bytes
        .get(4..4usize.saturating_add(len))
        .ok_or(ProtocolError::Truncated {
            len: bytes.len(),
            needed: 4usize.saturating_add(len),
        })
}

#[cfg(test)]
mod tests;
