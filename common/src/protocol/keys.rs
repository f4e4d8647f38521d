//! Every zenoh key expression of the protocol, and only here.
//!
//! All keys of a run live under `ata/<run>/`, so two runs on one bus never
//! see each other's jobs, and a site's access-control list can allow
//! workers exactly `ata/**`.

use crate::ids::{ArtifactHash, Incarnation, JobId, RunId, WorkerId};

/// Root of every ata key.
pub const ROOT: &str = "ata";

/// Liveliness token of a run's coordinator. Declared by the coordinator;
/// workers started without `--run` look for it to find the run to join.
pub fn coordinator_token(run: &RunId) -> String {
    format!("{ROOT}/{run}/coordinator")
}

/// Every coordinator token on the bus (liveliness get by workers).
pub fn any_coordinator_token() -> String {
    format!("{ROOT}/*/coordinator")
}

/// The run of a coordinator token, if `key` is one.
pub fn parse_coordinator_token(key: &str) -> Option<RunId> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let run = rest.strip_suffix("/coordinator")?;
    RunId::new(run)
}

/// Queryable of the coordinator for leases. Query payload: [`super::Hello`];
/// reply: [`super::LeaseReply`]. The coordinator may hold the query open
/// (long poll) until a job is ready.
pub fn lease(run: &RunId) -> String {
    format!("{ROOT}/{run}/lease")
}

/// Queryable of the coordinator for results. Query payload:
/// [`super::Report`]; reply: [`super::ReportAck`], sent only after the
/// result is written to the run log.
pub fn report(run: &RunId) -> String {
    format!("{ROOT}/{run}/report")
}

/// Progress and heartbeats of one job, published by the worker that runs
/// it; payload [`super::Progress`].
pub fn progress(run: &RunId, job: &JobId) -> String {
    format!("{ROOT}/{run}/progress/{job}")
}

/// What the coordinator subscribes to for every job's progress.
pub fn all_progress(run: &RunId) -> String {
    format!("{ROOT}/{run}/progress/*")
}

/// Liveliness token of one worker process, declared by the worker; the
/// coordinator watches them to notice lost workers. The incarnation is in
/// the key, so the token of one process never stands for another under
/// the same id.
pub fn worker_token(run: &RunId, worker: &WorkerId, incarnation: Incarnation) -> String {
    format!("{ROOT}/{run}/worker/{worker}/{incarnation}")
}

/// Every worker token of a run (liveliness subscriber of the coordinator).
pub fn all_worker_tokens(run: &RunId) -> String {
    format!("{ROOT}/{run}/worker/*/*")
}

/// The worker process of a worker token, if `key` is one of `run`'s.
pub fn parse_worker_token(run: &RunId, key: &str) -> Option<(WorkerId, Incarnation)> {
    let prefix = format!("{ROOT}/{run}/worker/");
    let (worker, incarnation) = key.strip_prefix(&prefix)?.split_once('/')?;
    Some((WorkerId::new(worker)?, Incarnation::parse(incarnation)?))
}

/// Queryable of the coordinator's artifact store for uploads. Query
/// payload: [`super::Upload`] with the chunk as tail; reply
/// [`super::UploadAck`].
pub fn upload(run: &RunId) -> String {
    format!("{ROOT}/{run}/artifact/upload")
}

/// Queryable of the coordinator's artifact store for downloads of one
/// artifact. Query payload [`super::Fetch`]; reply [`super::FetchReply`]
/// with the chunk as tail.
pub fn fetch(run: &RunId, hash: &ArtifactHash) -> String {
    format!("{ROOT}/{run}/artifact/fetch/{hash}")
}

/// What the coordinator's download queryable is declared on.
pub fn all_fetches(run: &RunId) -> String {
    format!("{ROOT}/{run}/artifact/fetch/*")
}

/// Queryable of the coordinator for `ata status`. Query payload
/// [`super::StatusQuery`]; reply a [`super::coordinator_to_worker::StatusReport`].
pub fn status(run: &RunId) -> String {
    format!("{ROOT}/{run}/status")
}

/// A replayed run-log message (`ata replay --publish`), under the run it
/// was logged by: `topic` without its leading `/` (`job/result`,
/// `rollout/scene`). Payload: the logged JSON, unchanged.
pub fn replay(run: &RunId, topic: &str) -> String {
    format!("{ROOT}/{run}/replay/{}", topic.trim_start_matches('/'))
}

/// Every replayed message of a run.
pub fn all_replay(run: &RunId) -> String {
    format!("{ROOT}/{run}/replay/**")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> RunId {
        RunId::new("r1").unwrap()
    }

    #[test]
    fn keys_are_valid_and_parse_back() {
        let worker = WorkerId::new("host-12").unwrap();
        let job = JobId::from_parts(&["pretrain", "milk"]).unwrap();
        let hash = ArtifactHash::of(b"x");
        for key in [
            coordinator_token(&run()),
            any_coordinator_token(),
            lease(&run()),
            report(&run()),
            progress(&run(), &job),
            all_progress(&run()),
            worker_token(&run(), &worker, Incarnation(7)),
            all_worker_tokens(&run()),
            upload(&run()),
            fetch(&run(), &hash),
            all_fetches(&run()),
            status(&run()),
        ] {
            assert!(
                zenoh::key_expr::KeyExpr::try_from(key.clone()).is_ok(),
                "{key}"
            );
            assert!(key.starts_with("ata/"), "{key}");
        }
        assert_eq!(
            parse_worker_token(&run(), &worker_token(&run(), &worker, Incarnation(7))),
            Some((worker, Incarnation(7)))
        );
        assert_eq!(
            parse_worker_token(&run(), "ata/r2/worker/x/0000000000000007"),
            None
        );
        assert_eq!(parse_worker_token(&run(), "ata/r1/worker/x"), None);
        assert_eq!(
            parse_coordinator_token(&coordinator_token(&run())),
            Some(run())
        );
        assert_eq!(parse_coordinator_token("ata/r1/lease"), None);
    }
}
