//! What the coordinator does with each message of its bus loop: a lease
//! query, a report, an upload chunk, progress, a status query; how the
//! scheduler's effects reach the run log; and the run's summary. The loop
//! itself, and the run's set-up, are in `mod.rs`.

use super::*;

pub(super) fn payload_of(query: &Query) -> Vec<u8> {
    query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default()
}

/// Messages dropped because they are not the protocol's (undecodable,
/// truncated, oversized, impossible), counted by key, so that a peer
/// flooding the bus cannot flood the log: each of the first
/// [`NAMED_DROPS`] on a key is logged, then every thousandth.
#[derive(Debug, Default)]
pub(crate) struct Dropped {
    by_key: std::collections::BTreeMap<&'static str, u64>,
}

/// Refused workers named in the run log, at most.
const MAX_REFUSED_NAMED: usize = 1024;

/// Drops named one by one in the log, per key.
pub(crate) const NAMED_DROPS: u64 = 20;

impl Dropped {
    pub(crate) fn note(&mut self, key: &'static str, reason: &dyn std::fmt::Display) {
        let n = self.by_key.entry(key).or_default();
        *n += 1;
        if *n <= NAMED_DROPS || n.is_multiple_of(1000) {
            tracing::warn!(key, dropped = *n, %reason, "dropped a message that is not the protocol's");
        }
    }

    /// `lease 3, report 1`, or `None` when nothing was dropped.
    pub(crate) fn tally(&self) -> Option<String> {
        (!self.by_key.is_empty()).then(|| {
            self.by_key
                .iter()
                .map(|(key, n)| format!("{key} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        })
    }
}

pub(super) async fn reply(query: &Query, payload: Vec<u8>) {
    if let Err(err) = query.reply(query.key_expr().clone(), payload).await {
        tracing::debug!(error = %err, "reply not sent");
    }
}

impl Coordinator {
    pub(super) fn now(&self) -> Millis {
        Millis(self.start.elapsed().as_millis() as u64)
    }

    pub(super) fn record_effects(&mut self) -> anyhow::Result<()> {
        let effects = self.scheduler.drain_effects();
        for effect in &effects {
            match effect {
                Effect::Job(JobEvent {
                    event: ata_common::runlog::JobEventKind::Leased,
                    ..
                }) => {
                    self.first_lease.get_or_insert_with(Instant::now);
                }
                Effect::Worker(WorkerEvent {
                    worker,
                    event,
                    reason,
                    ..
                }) => {
                    tracing::info!(worker = %worker, event = ?event, reason = reason.as_deref().unwrap_or(""), "worker");
                }
                // Failures the scheduler decides itself (no worker reported
                // them): too many lost leases, an input without an artifact.
                Effect::Job(JobEvent {
                    job,
                    attempt,
                    event: ata_common::runlog::JobEventKind::Failed,
                    worker: None,
                    reason,
                    ..
                }) => {
                    tracing::warn!(job = %job, attempt = %attempt, reason = reason.as_deref().unwrap_or(""), "job failed for good");
                }
                Effect::Job(JobEvent {
                    job,
                    attempt,
                    event: ata_common::runlog::JobEventKind::Requeued,
                    reason,
                    ..
                }) => {
                    tracing::info!(job = %job, attempt = %attempt, reason = reason.as_deref().unwrap_or(""), "re-queued");
                }
                _ => {}
            }
        }
        self.log.effects(&effects)?;
        Ok(())
    }

    pub(super) async fn on_lease(&mut self, query: Query) -> anyhow::Result<()> {
        let payload = payload_of(&query);
        let hello = match decode::<Hello>(&payload) {
            Ok((hello, _)) => hello,
            Err(err @ ProtocolError::Version { .. }) => {
                self.refuse(&query, &payload, err).await?;
                return Ok(());
            }
            // Garbage is no worker: dropped and counted, not logged as one.
            Err(err) => {
                self.dropped.note("lease", &err);
                let reason = format!("unreadable hello: {err}");
                reply(&query, encode(&LeaseReply::Refused { reason }, &[])).await;
                return Ok(());
            }
        };
        self.usage.host(&hello.host, hello.cores);
        let reply_msg = self.answer(&hello);
        self.record_effects()?;
        match reply_msg {
            LeaseReply::Wait { .. } if hello.free_slots > 0 => {
                self.parked.push(Parked {
                    query,
                    hello,
                    until: Instant::now() + LONG_POLL,
                });
            }
            other => reply(&query, encode(&other, &[])).await,
        }
        Ok(())
    }

    /// A hello we cannot read: another protocol version, or garbage.
    pub(super) async fn refuse(
        &mut self,
        query: &Query,
        payload: &[u8],
        err: ProtocolError,
    ) -> anyhow::Result<()> {
        // Best effort at naming the peer: the envelope of any version has
        // a body, and hellos of every version so far have a worker field.
        let who = serde_json::from_slice::<serde_json::Value>(payload.get(4..).unwrap_or_default())
            .ok()
            .and_then(|v| {
                v.get("body")?
                    .get("worker")?
                    .as_str()
                    .and_then(WorkerId::new)
            })
            // A name that is no worker id is not repeated into the log.
            .or_else(|| WorkerId::new("unknown"));
        let reason = match (&err, version_of(payload)) {
            (ProtocolError::Version { .. }, Ok(theirs)) => format!(
                "worker speaks protocol version {theirs}, this coordinator speaks {PROTOCOL_VERSION}"
            ),
            _ => format!("unreadable hello: {err}"),
        };
        // Once per worker in the run log: a peer asking again and again
        // is answered each time, and logged once.
        let first = who.as_ref().is_some_and(|w| {
            !self.refused.contains(w)
                && self.refused.len() < MAX_REFUSED_NAMED
                && self.refused.insert(w.clone())
        });
        if let Some(who) = who.filter(|_| first) {
            tracing::warn!(worker = %who, %reason, "refused a worker");
            self.log.worker_event(&WorkerEvent {
                worker: who,
                event: WorkerEventKind::Refused,
                host: None,
                backend: None,
                device: None,
                arithmetic: None,
                reason: Some(reason.clone()),
            })?;
        }
        reply(query, encode(&LeaseReply::Refused { reason }, &[])).await;
        Ok(())
    }

    pub(super) async fn retry_parked(&mut self, now: Instant) -> anyhow::Result<()> {
        if self.parked.is_empty() {
            return Ok(());
        }
        let parked = std::mem::take(&mut self.parked);
        for p in parked {
            let decision = self.answer(&p.hello);
            self.record_effects()?;
            match decision {
                LeaseReply::Wait { .. } if now < p.until => self.parked.push(p),
                LeaseReply::Wait { .. } => {
                    reply(&p.query, encode(&LeaseReply::Wait { retry_ms: 0 }, &[])).await;
                }
                other => reply(&p.query, encode(&other, &[])).await,
            }
        }
        Ok(())
    }

    /// The scheduler's reply to a hello (it answers every hello).
    fn answer(&mut self, hello: &Hello) -> LeaseReply {
        self.scheduler
            .handle(self.now(), SchedulerEvent::Hello(hello))
            .unwrap_or(LeaseReply::Wait { retry_ms: 0 })
    }

    pub(super) async fn release_parked(&mut self) {
        let answer = if self.scheduler.finished() {
            LeaseReply::Done
        } else {
            LeaseReply::Wait { retry_ms: 0 }
        };
        for p in std::mem::take(&mut self.parked) {
            reply(&p.query, encode(&answer, &[])).await;
        }
    }

    pub(super) async fn on_report(&mut self, query: Query) -> anyhow::Result<()> {
        let payload = payload_of(&query);
        let report = match decode::<Report>(&payload) {
            Ok((report, _)) => report,
            Err(err) => {
                self.dropped.note("report", &err);
                let ack = ReportAck::Rejected {
                    reason: err.to_string(),
                };
                reply(&query, encode(&ack, &[])).await;
                return Ok(());
            }
        };
        if let Some(ms) = report.process_cpu_ms {
            self.usage.cpu(
                &report.worker,
                report.incarnation,
                Duration::from_millis(ms),
            );
        }
        // The report of a lease this coordinator never gave (it restarted)
        // counts when the job waits for exactly that attempt.
        self.scheduler.handle(
            self.now(),
            SchedulerEvent::Adopt {
                worker: &report.worker,
                incarnation: report.incarnation,
                job: &report.job,
                attempt: report.attempt,
            },
        );
        let ack = match self.scheduler.classify_report(&report.job, report.attempt) {
            ReportDecision::Record => self.record_report(report)?,
            // A late or repeated report counts for nothing, but keep its
            // log: it may explain why a lease was lost.
            // A repeat never overwrites the log its attempt left.
            ReportDecision::Duplicate => {
                self.log
                    .job_log_once(&report.job, report.attempt, &report.log)?;
                ReportAck::Duplicate
            }
            ReportDecision::Stale => {
                self.log
                    .job_log_once(&report.job, report.attempt, &report.log)?;
                ReportAck::Stale
            }
            ReportDecision::Unknown => ReportAck::Rejected {
                reason: format!("run {} has no job {}", self.run, report.job),
            },
        };
        // Acknowledged only now: the result is in the run log.
        reply(&query, encode(&ack, &[])).await;
        if ack == ReportAck::Recorded {
            self.retry_parked(Instant::now()).await?;
        }
        Ok(())
    }

    pub(super) fn record_report(&mut self, report: Report) -> anyhow::Result<ReportAck> {
        if let Outcome::Finished(output) = &report.outcome
            && let Some(hash) = output
                .artifacts()
                .into_iter()
                .find(|h| !self.store.contains(h))
        {
            return Ok(ReportAck::Rejected {
                reason: format!("artifact {} was never uploaded", hash.short()),
            });
        }
        self.log.job_log(&report.job, report.attempt, &report.log)?;
        self.curve_epochs.remove(&report.job);
        if let Outcome::Finished(output) = &report.outcome {
            self.log.result(&JobResult {
                job: report.job.clone(),
                attempt: report.attempt,
                worker: report.worker.clone(),
                elapsed_ms: report.elapsed_ms,
                output: output.clone(),
            })?;
            self.last_result = Some(Instant::now());
            if let Some(job) = self.scheduler.job(&report.job) {
                self.pace.record(job.spec(), report.elapsed_ms);
            }
            if let JobOutput::Evaluate {
                recording: Some(hash),
                ..
            } = output
            {
                self.log_recording(&report.job, hash)?;
            }
        } else if let Outcome::Failed(f) = &report.outcome {
            tracing::warn!(job = %report.job, attempt = %report.attempt, worker = %report.worker, error = %f.message, log = %self.run_dir.join(job_log_path(&report.job, report.attempt)).display(), "job failed");
        }
        let affinity = matches!(
            report.outcome,
            Outcome::Finished(JobOutput::Affinity { .. })
        );
        self.scheduler.handle(
            self.now(),
            SchedulerEvent::Reported {
                job: &report.job,
                attempt: report.attempt,
                outcome: report.outcome,
            },
        );
        self.record_effects()?;
        if affinity {
            self.plan_follow_up()?;
        }
        self.log.flush()?;
        Ok(ReportAck::Recorded)
    }

    /// Adds the jobs the results so far made possible (the ATA arms once a
    /// replicate's affinity matrix is complete) and logs their plans.
    pub(super) fn plan_follow_up(&mut self) -> anyhow::Result<()> {
        let jobs = plan::follow_up(&self.experiment, &self.scheduler.outputs());
        let added = self
            .scheduler
            .extend(jobs.clone())
            .context("while planning the jobs that follow the affinity")?;
        for job in jobs.iter().filter(|j| added.contains(j.id())) {
            self.log.planned(job.logged())?;
        }
        if !added.is_empty() {
            tracing::info!(
                jobs = added.len(),
                "planned the arms that follow the affinity"
            );
        }
        self.record_effects()
    }

    /// Writes an evaluation's recorded rollouts into the log as
    /// `foxglove.SceneUpdate`s on one timeline starting now, each entity
    /// tagged with the job, trial and outcome. A recording that cannot be
    /// read is logged and skipped: the result itself is already recorded.
    pub(super) fn log_recording(&mut self, job: &JobId, hash: &ArtifactHash) -> anyhow::Result<()> {
        let path = self.store.path(hash);
        let recording: RolloutRecording = match std::fs::read(&path)
            .map_err(anyhow::Error::from)
            .and_then(|b| serde_json::from_slice(&b).map_err(anyhow::Error::from))
        {
            Ok(r) => r,
            Err(err) => {
                tracing::warn!(job = %job, error = %err, path = %path.display(), "unreadable rollout recording");
                return Ok(());
            }
        };
        let start = crate::runlog::unix_ns();
        for (log_time, update) in
            ata_common::foxglove::rollout_scenes(job.as_str(), recording, start)
        {
            self.log.scene(log_time, &update)?;
        }
        Ok(())
    }

    pub(super) async fn on_upload(&mut self, query: Query) -> anyhow::Result<()> {
        let payload = payload_of(&query);
        let ack = match decode::<Upload>(&payload) {
            Ok((upload, chunk)) => self.store.put_chunk(&upload, chunk)?,
            // Counted below, with the chunks the store refuses.
            Err(err) => UploadAck::Rejected {
                reason: err.to_string(),
            },
        };
        match &ack {
            UploadAck::Mismatch { got } => {
                tracing::warn!(got = %got.short(), "an upload did not match its hash; dropped");
            }
            UploadAck::Rejected { reason } => self.dropped.note("upload", reason),
            _ => {}
        }
        reply(&query, encode(&ack, &[])).await;
        Ok(())
    }

    pub(super) fn on_progress(&mut self, bytes: &[u8]) -> anyhow::Result<()> {
        let p = match decode::<ata_common::protocol::Progress>(bytes) {
            Ok((p, _)) => p,
            Err(err) => {
                self.dropped.note("progress", &err);
                return Ok(());
            }
        };
        self.scheduler.handle(
            self.now(),
            SchedulerEvent::Progress {
                worker: &p.worker,
                incarnation: p.incarnation,
                job: &p.job,
                attempt: p.attempt,
            },
        );
        self.record_effects()?;
        // Each epoch of an attempt is logged once: the worker streams them
        // in order, so one seen again is a repeat.
        if let Some(point) = p.curve
            && matches!(self.scheduler.state(&p.job), Some(JobState::Leased(l)) if l.attempt == p.attempt && l.worker == p.worker && l.incarnation == p.incarnation)
            && self
                .curve_epochs
                .get(&p.job)
                .is_none_or(|&(attempt, epoch)| attempt != p.attempt || point.epoch > epoch)
        {
            self.curve_epochs
                .insert(p.job.clone(), (p.attempt, point.epoch));
            self.log.curve(&CurveRecord {
                job: p.job,
                attempt: p.attempt,
                worker: p.worker,
                epoch: point.epoch,
                loss: point.loss,
                success: point.success,
            })?;
        }
        Ok(())
    }

    pub(super) async fn on_status(&mut self, query: Query) {
        let payload = payload_of(&query);
        if let Err(err) = decode::<StatusQuery>(&payload) {
            self.dropped.note("status", &err);
            return;
        }
        let report = self.status();
        reply(&query, encode(&report, &[])).await;
    }

    pub(super) fn status(&self) -> StatusReport {
        let counts = self.scheduler.counts();
        let elapsed = self.start.elapsed().as_secs_f64();
        StatusReport {
            run: self.run.clone(),
            experiment: self.experiment_name.clone(),
            jobs: counts.by_name(),
            remade: self.remade,
            workers: self
                .scheduler
                .workers()
                .into_iter()
                .map(|(worker, backend, alive, jobs)| WorkerStatus {
                    worker,
                    backend,
                    jobs,
                    alive,
                })
                .collect(),
            failures: self
                .scheduler
                .failures()
                .into_iter()
                .map(|(job, attempt, message)| FailureStatus {
                    log: job_log_path(&job, attempt),
                    job,
                    attempt,
                    message,
                })
                .collect(),
            elapsed_s: elapsed,
            eta_s: crate::display::eta(&self.scheduler, &self.pace, self.now()),
        }
    }

    pub(super) fn finish_log(&mut self) -> anyhow::Result<()> {
        self.record_effects()?;
        self.store.abandon_uploads();
        if let Some(tally) = self.dropped.tally() {
            tracing::warn!(%tally, "messages dropped over the run, by key");
        }
        if let Some(usage) = self.core_usage() {
            self.log.usage(&usage)?;
        }
        self.log.finish()?;
        Ok(())
    }

    pub(super) fn makespan(&self) -> Option<Duration> {
        self.first_lease
            .zip(self.last_result)
            .map(|(a, b)| b.saturating_duration_since(a))
    }

    pub(super) fn core_usage(&self) -> Option<CoreUsage> {
        self.usage.usage(self.makespan()?)
    }

    pub(super) fn summary(&self) -> RunSummary {
        let counts = self.scheduler.counts();
        let failed = self.scheduler.failed_jobs().into_iter().collect();
        RunSummary {
            run: self.run.clone(),
            run_dir: self.run_dir.clone(),
            log: self.log.path().to_owned(),
            wall: self.start.elapsed(),
            makespan: self.makespan(),
            usage: self.core_usage(),
            done: counts.done,
            failed,
            skipped: counts.skipped,
            total: counts.total,
            outputs: self.scheduler.outputs(),
        }
    }
}
