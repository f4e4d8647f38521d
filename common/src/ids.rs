//! Identifier newtypes, so two ids of one raw type never sit side by side.

use std::fmt;

use serde::{Deserialize, Serialize};

/// A task of the suite, by its snake_case name (`"alphabet_soup"`): one of
/// [`TASK_NAMES`], checked wherever one is made or read, so a name the
/// suite does not have is refused where it enters (an experiment file, a
/// message) rather than where a worker first looks it up.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct TaskId(usize);

/// A task name the suite does not have.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown task `{name}` (the suite's tasks: {})", TASK_NAMES.join(", "))]
pub struct UnknownTask {
    pub name: String,
}

impl TaskId {
    /// The suite's task named `name`.
    pub fn parse(name: &str) -> Result<Self, UnknownTask> {
        TASK_NAMES
            .iter()
            .position(|t| *t == name)
            .map(Self)
            .ok_or_else(|| UnknownTask {
                name: name.to_owned(),
            })
    }

    pub fn as_str(self) -> &'static str {
        TASK_NAMES[self.0]
    }

    /// Its object's family and target spot.
    pub fn layout(self) -> (Family, Spot) {
        TASK_LAYOUT[self.0]
    }
}

/// By name, as the strings they stand for sort.
impl Ord for TaskId {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.as_str().cmp(other.as_str())
    }
}

impl PartialOrd for TaskId {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl fmt::Debug for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("TaskId").field(&self.as_str()).finish()
    }
}

/// `tasks`' names joined by `sep`.
pub fn join_tasks(tasks: &[TaskId], sep: &str) -> String {
    let names: Vec<&str> = tasks.iter().map(|t| t.as_str()).collect();
    names.join(sep)
}

impl PartialEq<&str> for TaskId {
    fn eq(&self, name: &&str) -> bool {
        self.as_str() == *name
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for TaskId {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for TaskId {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        Self::parse(&name).map_err(serde::de::Error::custom)
    }
}

/// The suite's ten tasks in catalogue order, so the coordinator can check
/// an experiment's task names without the simulator (the worker's suite
/// asserts that its catalogue matches).
pub const TASK_NAMES: [&str; 10] = [
    "alphabet_soup",
    "tomato_sauce",
    "milk",
    "orange_juice",
    "cream_cheese",
    "butter",
    "chocolate_pudding",
    "bbq_sauce",
    "ketchup",
    "salad_dressing",
];

/// The task suite a run's episodes are simulated in. Both hold the same ten
/// pick-and-place tasks ([`TASK_NAMES`], LIBERO-Object's objects); a
/// message or file without the field means the look-alike, which is what
/// every log before LIBERO ran on.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum SuiteName {
    /// The authored look-alike of LIBERO-Object: primitive shapes and a
    /// floating gripper, seeded layouts (fast; the tests' suite).
    #[default]
    Lookalike,
    /// LIBERO-Object itself: LIBERO's task files, objects and initial
    /// states, robosuite's Panda under OSC_POSE.
    LiberoObject,
}

impl SuiteName {
    /// For `skip_serializing_if`: the look-alike is written as nothing.
    pub fn is_lookalike(&self) -> bool {
        *self == Self::Lookalike
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Lookalike => "lookalike",
            Self::LiberoObject => "libero_object",
        }
    }
}

/// Shape family of a task's object: decides its collision geometry and how
/// the expert grasps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Upright cylinder.
    Can,
    /// Upright square box.
    Carton,
    /// Box lying flat.
    FlatBox,
    /// Wide cylinder body under a narrow neck.
    Bottle,
}

/// Which of the two target spots a task puts its object on (LIBERO's
/// layout): a task's trajectory depends on it, its grasp on the family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Spot {
    A,
    B,
}

/// Each task's family and spot, in [`TASK_NAMES`] order, so the coordinator
/// can tell which factor transfer follows (the worker's catalogue asserts
/// that it matches).
pub const TASK_LAYOUT: [(Family, Spot); 10] = [
    (Family::Can, Spot::A),
    (Family::Can, Spot::B),
    (Family::Carton, Spot::A),
    (Family::Carton, Spot::B),
    (Family::FlatBox, Spot::B),
    (Family::FlatBox, Spot::A),
    (Family::FlatBox, Spot::A),
    (Family::Bottle, Spot::B),
    (Family::Bottle, Spot::A),
    (Family::Bottle, Spot::B),
];

/// Checks that `name` is usable as one chunk of a zenoh key expression and
/// as a file name: ASCII letters, digits, `_`, `-` and `.`, not empty.
pub fn is_key_chunk(name: &str) -> bool {
    !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// Reads a string-backed id from serde only through its check, so that
/// no message or log can carry an id its constructor would refuse (a job
/// id with a `/`, an artifact hash that is a path).
macro_rules! checked_on_read {
    ($name:ident, $check:expr, $what:literal) => {
        impl TryFrom<String> for $name {
            type Error = String;
            fn try_from(text: String) -> Result<Self, String> {
                if $check(text.as_str()) {
                    Ok(Self(text))
                } else {
                    Err(format!(concat!("{:?} is not ", $what), text))
                }
            }
        }

        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }
    };
}

macro_rules! key_id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        checked_on_read!($name, is_key_chunk, "a key chunk (ASCII letters, digits, `_`, `-`, `.`)");

        impl $name {
            /// `None` unless `name` is one key chunk (see [`is_key_chunk`]).
            pub fn new(name: impl Into<String>) -> Option<Self> {
                let name = name.into();
                is_key_chunk(&name).then_some(Self(name))
            }

            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

key_id!(
    /// One run of an experiment: the `<run>` of every bus key, and the name
    /// of its run directory.
    RunId
);
key_id!(
    /// A worker process on the bus (`host-pid` unless given).
    WorkerId
);

/// A job of a run's graph, e.g. `pretrain.milk` or `finetune.milk.butter`:
/// `/`-free so that it is one key chunk and one file name.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct JobId(String);

checked_on_read!(
    JobId,
    is_key_chunk,
    "a job id (ASCII letters, digits, `_`, `-`, `.`)"
);

impl JobId {
    /// Joins `parts` with `.`; `None` if the result is not one key chunk.
    pub fn from_parts(parts: &[&str]) -> Option<Self> {
        let name = parts.join(".");
        is_key_chunk(&name).then_some(Self(name))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for JobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Which lease of a job: the first is 1. A result counts only for the
/// attempt that holds the lease, so a retried job's late result is ignored.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, Default,
)]
#[serde(transparent)]
pub struct Attempt(pub u32);

impl fmt::Display for Attempt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One process of a worker: a nonce drawn when the process starts. Two
/// processes under one [`WorkerId`] (two hosts given the same `--id`, a
/// restarted worker whose old session has not timed out, the workers of a
/// crashed coordinator beside a resumed one's) are never taken for one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Incarnation(pub u64);

impl Incarnation {
    /// A fresh nonce: std's per-process random hasher keys, mixed with the
    /// pid and the clock, so two processes never draw the same one.
    pub fn fresh() -> Self {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        h.write_u128(now);
        Self(h.finish())
    }

    /// Parses the 16 hex digits of [`fmt::Display`].
    pub fn parse(text: &str) -> Option<Self> {
        (text.len() == 16)
            .then(|| u64::from_str_radix(text, 16).ok())
            .flatten()
            .map(Self)
    }
}

impl fmt::Display for Incarnation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:016x}", self.0)
    }
}

/// Content address of an artifact: the lowercase hex SHA-256 of its bytes.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct ArtifactHash(String);

checked_on_read!(
    ArtifactHash,
    |t: &str| ArtifactHash::parse(t).is_some(),
    "an artifact hash (64 lowercase hex digits)"
);

impl ArtifactHash {
    pub fn of(bytes: &[u8]) -> Self {
        use sha2::Digest;
        Self(hex::encode(sha2::Sha256::digest(bytes)))
    }

    /// The hash of a SHA-256 digest computed elsewhere (incrementally).
    pub fn from_digest(digest: &[u8]) -> Self {
        Self(hex::encode(digest))
    }

    /// Parses a 64-digit lowercase hex string.
    pub fn parse(text: &str) -> Option<Self> {
        (text.len() == 64 && text.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')))
            .then(|| Self(text.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The first 12 digits, for logs and file listings.
    pub fn short(&self) -> &str {
        &self.0[..12]
    }
}

impl fmt::Display for ArtifactHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ids read from a message or a log pass the same check as their
    /// constructors: an artifact hash that is a path, or a job id with a
    /// `/`, is refused as read, and good ones read back as written.
    #[test]
    fn ids_are_checked_as_they_are_read() {
        let hash = ArtifactHash::of(b"a");
        let text = serde_json::to_string(&hash).unwrap();
        assert_eq!(serde_json::from_str::<ArtifactHash>(&text).unwrap(), hash);
        for bad in ["\"../../etc/passwd\"", "\"ABC\"", "\"\""] {
            assert!(serde_json::from_str::<ArtifactHash>(bad).is_err(), "{bad}");
        }
        let job = JobId::from_parts(&["seed-0", "pretrain", "milk"]).unwrap();
        let text = serde_json::to_string(&job).unwrap();
        assert_eq!(text, "\"seed-0.pretrain.milk\"");
        assert_eq!(serde_json::from_str::<JobId>(&text).unwrap(), job);
        for bad in ["\"a/b\"", "\"..\"", "\"\""] {
            let err = serde_json::from_str::<JobId>(bad).unwrap_err().to_string();
            assert!(err.contains("is not a job id"), "{bad}: {err}");
            assert!(serde_json::from_str::<WorkerId>(bad).is_err(), "{bad}");
            assert!(serde_json::from_str::<RunId>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn task_ids_are_the_suites_names_and_nothing_else() {
        let milk = TaskId::parse("milk").unwrap();
        assert_eq!(milk.as_str(), "milk");
        assert_eq!(milk.to_string(), "milk");
        assert_eq!(milk.layout(), (Family::Carton, Spot::A));
        let err = TaskId::parse("banana").unwrap_err().to_string();
        assert!(
            err.contains("banana") && err.contains("salad_dressing"),
            "{err}"
        );
        // On the wire: the bare name, and an unknown one is refused as read.
        assert_eq!(serde_json::to_string(&milk).unwrap(), "\"milk\"");
        assert_eq!(serde_json::from_str::<TaskId>("\"milk\"").unwrap(), milk);
        let refused = serde_json::from_str::<TaskId>("\"banana\"").unwrap_err();
        assert!(refused.to_string().contains("unknown task `banana`"));
        // Ordered by name, as the strings they replaced.
        let mut all: Vec<TaskId> = TASK_NAMES.map(|t| TaskId::parse(t).unwrap()).to_vec();
        all.sort();
        let mut names = TASK_NAMES.to_vec();
        names.sort_unstable();
        assert_eq!(all.iter().map(|t| t.as_str()).collect::<Vec<_>>(), names);
        assert_eq!(join_tasks(&all[..2], "-"), "alphabet_soup-bbq_sauce");
    }

    #[test]
    fn key_chunks() {
        assert!(RunId::new("quick-20261212").is_some());
        for bad in ["", "a/b", "a*", "$x", "a b", "..", "x?y", "a#b"] {
            assert!(RunId::new(bad).is_none(), "{bad:?}");
        }
        assert_eq!(
            JobId::from_parts(&["finetune", "milk", "butter"]).map(|j| j.0),
            Some("finetune.milk.butter".into())
        );
    }

    #[test]
    fn artifact_hash_is_sha256() {
        let h = ArtifactHash::of(b"abc");
        assert_eq!(
            h.as_str(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(ArtifactHash::parse(h.as_str()), Some(h.clone()));
        assert_eq!(ArtifactHash::parse("BA78"), None);
        assert_eq!(h.short(), "ba7816bf8f01");
    }

    #[test]
    fn incarnations_differ_and_parse_back() {
        let (a, b) = (Incarnation::fresh(), Incarnation::fresh());
        assert_ne!(a, b);
        assert_eq!(Incarnation::parse(&a.to_string()), Some(a));
        assert_eq!(Incarnation::parse("12"), None);
        assert_eq!(Incarnation::parse("zzzzzzzzzzzzzzzz"), None);
    }
}
