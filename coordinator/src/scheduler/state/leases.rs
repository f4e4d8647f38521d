//! Leases: which ready job a worker's hello gets, what its spec's inputs
//! resolve to, adopting a lease after a restart, progress, and the
//! worker's report (done, or failed and retried or given up).

use super::*;

impl Scheduler {
    /// Why `hello`'s worker may not work on this run: its CPU arithmetic
    /// is not the run's. The first worker that names one fixes the run's.
    fn other_arithmetic(&mut self, hello: &Hello) -> Option<String> {
        let theirs = hello.arithmetic.as_ref()?;
        match &self.arithmetic {
            None => {
                self.arithmetic = Some(theirs.clone());
                None
            }
            Some(ours) if ours == theirs => None,
            Some(ours) => Some(format!(
                "worker {} computes in {theirs} arithmetic and this run in {ours}: the two give different bytes for the same job, so a run keeps to one (run this worker in another run, or on a CPU of the run's class)",
                hello.worker
            )),
        }
    }

    /// An event of `hello`'s worker, as its hello describes it.
    fn worker_event(&mut self, hello: &Hello, event: WorkerEventKind, reason: Option<String>) {
        self.effects.push(Effect::Worker(WorkerEvent {
            worker: hello.worker.clone(),
            event,
            host: Some(hello.host.clone()),
            backend: Some(hello.backend),
            device: hello.device.clone(),
            arithmetic: hello.arithmetic.clone(),
            reason,
        }));
    }

    /// The run's class of CPU arithmetic, once a worker or the log has
    /// named it.
    pub fn arithmetic(&self) -> Option<&str> {
        self.arithmetic.as_deref()
    }

    /// Fixes the run's class of CPU arithmetic before any worker joins (a
    /// resumed run keeps its log's).
    pub fn keep_arithmetic(&mut self, arithmetic: String) {
        self.arithmetic = Some(arithmetic);
    }

    /// A worker asks for work (or re-announces what it holds). An id held
    /// by another live process is refused; one whose process was lost is
    /// taken over, and the lost process's leases are re-queued.
    pub(in crate::scheduler) fn hello(&mut self, now: Millis, hello: &Hello) -> LeaseReply {
        if let Some(reason) = self.other_arithmetic(hello) {
            // Once in the log: a refused worker that asks again is
            // answered the same, not logged again.
            if self.refused.len() < MAX_REFUSED_LOGGED && self.refused.insert(hello.worker.clone())
            {
                self.worker_event(hello, WorkerEventKind::Refused, Some(reason.clone()));
            }
            return LeaseReply::Refused { reason };
        }
        let mut event = None;
        match self.workers.get(&hello.worker) {
            None => event = Some(WorkerEventKind::Joined),
            Some(w) if w.incarnation == hello.incarnation => {
                if matches!(w.liveness, Liveness::Lost { .. }) {
                    event = Some(WorkerEventKind::Returned);
                }
            }
            Some(w) if w.liveness == Liveness::Alive => {
                let reason = format!(
                    "worker id {} is taken by a live process (host {}, pid {}, incarnation {}); this one (host {}, pid {}, incarnation {}) needs its own --id",
                    hello.worker,
                    w.host,
                    w.pid,
                    w.incarnation,
                    hello.host,
                    hello.pid,
                    hello.incarnation
                );
                self.worker_event(hello, WorkerEventKind::Refused, Some(reason.clone()));
                return LeaseReply::Refused { reason };
            }
            Some(w) => {
                // The id's old process is lost: this one replaces it, and
                // what the old one held will never be reported by this one.
                let reason = format!(
                    "worker {} came back as another process (pid {} -> {})",
                    hello.worker, w.pid, hello.pid
                );
                let old = w.incarnation;
                for id in self.leases_of(&hello.worker, old) {
                    self.requeue_infra(&id, reason.clone());
                }
                event = Some(WorkerEventKind::Joined);
            }
        }
        if let Some(event) = event {
            self.worker_event(hello, event, None);
        }
        // Its slots: what it has free and what it runs (leases whose jobs
        // have run are on their way out and hold none).
        let running = hello.holding.iter().filter(|h| !h.ran).count() as u32;
        let slots = self
            .workers
            .get(&hello.worker)
            .filter(|w| w.incarnation == hello.incarnation)
            .map_or(0, |w| w.slots)
            .max(hello.free_slots + running);
        self.workers.insert(
            hello.worker.clone(),
            Worker {
                incarnation: hello.incarnation,
                backend: hello.backend,
                device: hello.device.clone(),
                arithmetic: hello.arithmetic.clone(),
                host: hello.host.clone(),
                pid: hello.pid,
                slots,
                liveness: Liveness::Alive,
            },
        );
        // Reconcile: a lease this worker does not say it holds was lost on
        // the way (a reply that never arrived); a held one it still has is
        // alive again.
        let held: BTreeSet<(&JobId, Attempt)> =
            hello.holding.iter().map(|h| (&h.job, h.attempt)).collect();
        let mut lost = Vec::new();
        for id in &self.leased {
            let Some(job) = self.jobs.get_mut(id) else {
                continue;
            };
            if let JobState::Leased(lease) = &mut job.state
                && lease.worker == hello.worker
                && lease.incarnation == hello.incarnation
            {
                if held.contains(&(id, lease.attempt)) {
                    lease.last_heard = now;
                } else {
                    lost.push(id.clone());
                }
            }
        }
        for id in lost {
            self.requeue_infra(&id, "the worker no longer holds the lease".into());
        }
        for h in &hello.holding {
            self.adopt(now, &hello.worker, hello.incarnation, &h.job, h.attempt);
        }

        if self.finished() {
            return LeaseReply::Done;
        }
        if hello.free_slots == 0 || self.stopping {
            return LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            };
        }
        let (best, critical) = match self.pick(hello) {
            Some((id, critical)) => (Some(id), critical),
            None => (None, false),
        };
        if !critical && self.awaited_report_goes_deeper(hello, best.as_ref()) {
            return LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            };
        }
        match best {
            Some(id) => self.lease(now, &id, (&hello.worker, hello.incarnation)),
            None => LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            },
        }
    }

    /// Whether a job this worker has run, its report still on the way,
    /// makes ready a job the worker could take that is deeper than `best`.
    /// Then the hello waits for that report (the server parks it and asks
    /// again once the report is recorded) instead of starting another
    /// chain: the worker frees a slot before it uploads and reports, so its
    /// next hello usually arrives first.
    fn awaited_report_goes_deeper(&self, hello: &Hello, best: Option<&JobId>) -> bool {
        let best_depth = best.and_then(|id| self.jobs.get(id)).map(|j| j.depth);
        hello.holding.iter().filter(|h| h.ran).any(|h| {
            let Some(job) = self.jobs.get(&h.job) else {
                return false;
            };
            let ours = matches!(&job.state, JobState::Leased(l)
                if l.worker == hello.worker
                    && l.incarnation == hello.incarnation
                    && l.attempt == h.attempt);
            ours && job.dependents.iter().any(|d| {
                self.unblocked_once(d, Some(&h.job))
                    && self.jobs.get(d).is_some_and(|next| {
                        fits(next, hello) && best_depth.is_none_or(|b| next.depth > b)
                    })
            })
        })
    }

    /// The best ready job for this worker: one it can run, the deepest in
    /// the job graph first (an evaluation before the fine-tune of another
    /// chain, a fine-tune before the next pre-training), then the one with
    /// fewest inputs it would have to fetch (its cache lacks), then plan
    /// order. Depth first keeps the chains under way to one per busy
    /// worker: a run stopped and carried to a fresh machine loses only those
    /// (a finished pre-training whose fine-tune has not run must run again
    /// there, its checkpoint gone with the old store). Counting what is
    /// missing rather than what is cached keeps a job with many inputs from
    /// going first for having many.
    ///
    /// Except in the run's tail: once the work left (`work.rs`'s estimates)
    /// per live slot is at most twice the longest chain a ready job starts,
    /// that job goes first, whatever its depth. A list schedule can end
    /// up to one such chain after the work's even share (Graham's bound),
    /// and depth first does: it leaves the long pre-trainings to the end
    /// while short deep jobs go first, and a worker idles while the last
    /// one runs. Longest chain first from there packs the short jobs in
    /// around the long ones; before it, chains are short beside the work
    /// left and depth first decides. One slot ends at the sum of the work
    /// in any order, so there depth first always decides. The flag says
    /// the tail rule picked.
    ///
    ///
    /// Both orders are kept as indexes of the ready jobs, so a hello reads
    /// the front of each until the first job that fits with nothing to
    /// fetch, not the whole queue (`ata bench scale`); the longest chain is
    /// looked for only where it could meet the tail rule's bound. The
    /// tests check every pick against reading the whole queue.
    pub(super) fn pick(&self, hello: &Hello) -> Option<(JobId, bool)> {
        let picked = self.pick_from_the_indexes(hello);
        #[cfg(test)]
        assert_eq!(picked, self.pick_reading_everything(hello), "the pick");
        picked
    }

    fn pick_from_the_indexes(&self, hello: &Hello) -> Option<(JobId, bool)> {
        let (best, best_chain) = self.deepest(hello)?;
        let slots = self.live_slots();
        let bound = |chain: u64| chain.saturating_mul(2 * slots) >= self.work_left();
        let tail_possible = self.config.tail_rule
            && slots > 1
            && self
                .ready_long
                .first()
                .is_some_and(|(chain, _, _, _)| chain.0 > best_chain && bound(chain.0));
        if tail_possible
            && let Some((critical, chain)) = self.front(
                hello,
                self.ready_long.iter().map(|(c, d, _, id)| ((c.0, d.0), id)),
            )
            && chain > best_chain
            && bound(chain)
        {
            return Some((critical, true));
        }
        Some((best, false))
    }

    /// The deepest ready job the worker can run, fewest inputs to fetch
    /// first, then plan order, and its chain. The first job that fits
    /// gives the depth; if it needs a fetch, the ready jobs reading what
    /// the worker holds (and those reading nothing) are asked for one that
    /// needs none, and only if
    /// none does (and the first needs more than one) is the rest of that
    /// depth read.
    fn deepest(&self, hello: &Hello) -> Option<(JobId, u64)> {
        let mut fitting = self
            .ready_deep
            .iter()
            .filter_map(|(d, _, id)| Some((d.0, id, self.jobs.get(id)?)))
            .filter(|(_, _, job)| fits(job, hello));
        let (depth, first, job) = fitting.next()?;
        let missing = self.missing_inputs(job, hello);
        if missing == 0 {
            return Some((first.clone(), job.chain));
        }
        let held = hello
            .cached
            .iter()
            .filter_map(|hash| self.ready_readers.get(hash))
            .flatten()
            .chain(&self.ready_bare)
            .filter_map(|(order, id)| Some((order, id, self.jobs.get(id)?)))
            .filter(|(_, _, j)| j.depth == depth && fits(j, hello))
            .filter(|(_, _, j)| self.missing_inputs(j, hello) == 0)
            .min_by_key(|(order, _, _)| **order);
        if let Some((_, id, j)) = held {
            return Some((id.clone(), j.chain));
        }
        if missing == 1 {
            return Some((first.clone(), job.chain));
        }
        self.front(
            hello,
            self.ready_deep
                .iter()
                .filter(|(d, _, _)| d.0 == depth)
                .map(|(d, _, id)| (d.0, id)),
        )
    }

    /// Among ready jobs in an index's order, grouped by `rank` (equal ranks
    /// adjacent): the first of the first rank with a job that fits, with
    /// the fewest inputs to fetch, and that job's chain.
    fn front<'a, K: PartialEq>(
        &self,
        hello: &Hello,
        index: impl Iterator<Item = (K, &'a JobId)>,
    ) -> Option<(JobId, u64)> {
        let mut best: Option<(K, usize, &JobId, u64)> = None;
        for (rank, id) in index {
            if best.as_ref().is_some_and(|(r, _, _, _)| *r != rank) {
                break;
            }
            let Some(job) = self.jobs.get(id) else {
                continue;
            };
            if !fits(job, hello) {
                continue;
            }
            let missing = self.missing_inputs(job, hello);
            if best
                .as_ref()
                .is_none_or(|(_, fewest, _, _)| missing < *fewest)
            {
                let done = missing == 0;
                best = Some((rank, missing, id, job.chain));
                if done {
                    break;
                }
            }
        }
        best.map(|(_, _, id, chain)| (id.clone(), chain))
    }

    /// Inputs of `job` the worker's cache lacks.
    fn missing_inputs(&self, job: &Job, hello: &Hello) -> usize {
        self.resolved_inputs(job)
            .iter()
            .filter(|h| !hello.cached.contains(h))
            .count()
    }

    /// [`Self::pick`] by reading every ready job: the reference the
    /// indexes are tested against.
    #[cfg(test)]
    fn pick_reading_everything(&self, hello: &Hello) -> Option<(JobId, bool)> {
        let slots = self.live_slots();
        let mut best: Option<(usize, usize, &Job, &JobId)> = None;
        let mut longest: Option<(u64, usize, usize, &JobId)> = None;
        for (_, id) in &self.ready {
            let Some(job) = self.jobs.get(id) else {
                continue;
            };
            if !fits(job, hello) {
                continue;
            }
            let missing = self.missing_inputs(job, hello);
            let better = best.is_none_or(|(depth, fewest, _, _)| {
                job.depth > depth || (job.depth == depth && missing < fewest)
            });
            if better {
                best = Some((job.depth, missing, job, id));
            }
            // Ties as depth first breaks them, so equal chains change
            // nothing.
            let longer = longest.is_none_or(|(chain, depth, fewest, _)| {
                (job.chain, job.depth, std::cmp::Reverse(missing))
                    > (chain, depth, std::cmp::Reverse(fewest))
            });
            if longer {
                longest = Some((job.chain, job.depth, missing, id));
            }
        }
        let (_, _, job, id) = best?;
        if let Some((chain, _, _, critical)) = longest
            && self.config.tail_rule
            && slots > 1
            && chain > job.chain
            && chain.saturating_mul(2 * slots) >= self.work_left()
        {
            return Some((critical.clone(), true));
        }
        Some((id.clone(), false))
    }

    /// An input's content address: its own, or its producer's output once
    /// the producer is done.
    pub(super) fn resolve(&self, input: &ArtifactRef) -> Option<ArtifactHash> {
        match input.producer() {
            None => input.hash().cloned(),
            Some(dep) => match self.jobs.get(dep).map(|d| &d.state) {
                Some(JobState::Done(done)) => input.resolve(&done.output),
                _ => None,
            },
        }
    }

    pub(super) fn resolved_inputs(&self, job: &Job) -> Vec<ArtifactHash> {
        job.planned
            .spec()
            .inputs()
            .into_iter()
            .filter_map(|input| self.resolve(input))
            .collect()
    }

    pub(super) fn lease(
        &mut self,
        now: Millis,
        id: &JobId,
        worker: (&WorkerId, Incarnation),
    ) -> LeaseReply {
        // Each input's content address, from its producer's output.
        let resolved: Vec<Option<ArtifactHash>> = match self.jobs.get(id) {
            Some(job) => job
                .planned
                .spec()
                .inputs()
                .into_iter()
                .map(|input| self.resolve(input))
                .collect(),
            None => Vec::new(),
        };
        let Some(job) = self.jobs.get_mut(id) else {
            return LeaseReply::Wait {
                retry_ms: self.config.heartbeat_ms,
            };
        };
        let mut spec = job.planned.spec().clone();
        for (input, hash) in spec.inputs_mut().into_iter().zip(resolved) {
            if let Some(dep) = input.producer().cloned() {
                match hash {
                    Some(hash) => *input = ArtifactRef::Hash(hash),
                    // The dependency is done but made no such artifact: a
                    // plan error that `new` cannot see; fail the job clearly.
                    None => {
                        let reason = format!("input {dep} produced no artifact");
                        let attempt = Attempt(job.leases);
                        self.set_state(
                            id,
                            JobState::Failed {
                                reason: reason.clone(),
                            },
                        );
                        self.effects.push(Effect::Job(JobEvent {
                            job: id.clone(),
                            attempt,
                            event: JobEventKind::Failed,
                            worker: None,
                            reason: Some(reason),
                            log: None,
                        }));
                        let id = id.clone();
                        self.skip_dependents(&id);
                        return LeaseReply::Wait {
                            retry_ms: self.config.heartbeat_ms,
                        };
                    }
                }
            }
        }
        job.leases += 1;
        let attempt = Attempt(job.leases);
        self.grant(id, worker, attempt, now, None);
        LeaseReply::Job(Box::new(Lease {
            job: id.clone(),
            attempt,
            spec,
            heartbeat_ms: self.config.heartbeat_ms,
        }))
    }

    /// Puts ready job `id` in the `Leased` state and records it.
    pub(super) fn grant(
        &mut self,
        id: &JobId,
        (worker, incarnation): (&WorkerId, Incarnation),
        attempt: Attempt,
        now: Millis,
        reason: Option<String>,
    ) {
        if !self.jobs.contains_key(id) {
            return;
        }
        self.set_state(
            id,
            JobState::Leased(Leased {
                worker: worker.clone(),
                incarnation,
                attempt,
                since: now,
                last_heard: now,
                // An adopted lease was already running.
                started: reason.is_some(),
            }),
        );
        self.effects.push(Effect::Job(JobEvent {
            job: id.clone(),
            attempt,
            event: JobEventKind::Leased,
            worker: Some(worker.clone()),
            reason,
            log: None,
        }));
    }

    /// A worker says it holds attempt `attempt` of a job that is ready
    /// again: after a coordinator restart (or a lost worker come back before
    /// anyone else took the job) the lease is its again, so its result
    /// counts and nothing runs twice. Only the latest lease can be adopted,
    /// and never an attempt whose failure is already recorded.
    pub(in crate::scheduler) fn adopt(
        &mut self,
        now: Millis,
        worker: &WorkerId,
        incarnation: Incarnation,
        id: &JobId,
        attempt: Attempt,
    ) -> bool {
        let Some(job) = self.jobs.get_mut(id) else {
            return false;
        };
        if job.state != JobState::Ready
            || attempt.0 == 0
            || job.leases != attempt.0
            || job.failures.iter().any(|(a, _)| *a == attempt)
        {
            return false;
        }
        self.grant(
            id,
            (worker, incarnation),
            attempt,
            now,
            Some("re-announced by the worker that holds it".into()),
        );
        true
    }

    /// Progress of a job: the lease is alive (if this process holds it).
    pub(in crate::scheduler) fn progress(
        &mut self,
        now: Millis,
        (worker, incarnation): (&WorkerId, Incarnation),
        job: &JobId,
        attempt: Attempt,
    ) {
        let Some(entry) = self.jobs.get_mut(job) else {
            return;
        };
        if let JobState::Leased(lease) = &mut entry.state
            && &lease.worker == worker
            && lease.incarnation == incarnation
            && lease.attempt == attempt
        {
            lease.last_heard = now;
            if !lease.started {
                lease.started = true;
                self.effects.push(Effect::Job(JobEvent {
                    job: job.clone(),
                    attempt,
                    event: JobEventKind::Started,
                    worker: Some(worker.clone()),
                    reason: None,
                    log: None,
                }));
            }
        }
    }

    /// Whether a report should be recorded; changes nothing.
    pub fn classify_report(&self, job: &JobId, attempt: Attempt) -> ReportDecision {
        match self.jobs.get(job).map(|j| &j.state) {
            None => ReportDecision::Unknown,
            Some(JobState::Leased(lease)) if lease.attempt == attempt => ReportDecision::Record,
            Some(JobState::Done(_)) => ReportDecision::Duplicate,
            Some(_) => ReportDecision::Stale,
        }
    }

    /// Applies a report that [`Self::classify_report`] said to record and
    /// that is now in the run log.
    pub(in crate::scheduler) fn apply_report(
        &mut self,
        job: &JobId,
        attempt: Attempt,
        outcome: Outcome,
    ) {
        if self.classify_report(job, attempt) != ReportDecision::Record {
            return;
        }
        let Some(entry) = self.jobs.get_mut(job) else {
            return;
        };
        let worker = match &entry.state {
            JobState::Leased(l) => l.worker.clone(),
            _ => return,
        };
        match outcome {
            Outcome::Finished(output) => {
                let dependents = entry.dependents.clone();
                self.set_state(
                    job,
                    JobState::Done(Done {
                        worker: worker.clone(),
                        attempt,
                        output,
                    }),
                );
                self.effects.push(Effect::Job(JobEvent {
                    job: job.clone(),
                    attempt,
                    event: JobEventKind::Finished,
                    worker: Some(worker),
                    reason: None,
                    log: None,
                }));
                for dependent in dependents {
                    if self.unblocked(&dependent) {
                        self.make_ready(&dependent);
                    }
                }
            }
            Outcome::Failed(failure) => self.failed(job, attempt, worker, failure),
        }
    }

    pub(super) fn failed(
        &mut self,
        id: &JobId,
        attempt: Attempt,
        worker: WorkerId,
        failure: JobFailure,
    ) {
        self.effects.push(Effect::Job(JobEvent {
            job: id.clone(),
            attempt,
            event: JobEventKind::Failed,
            worker: Some(worker),
            reason: Some(failure.message.clone()),
            log: None,
        }));
        if failure.kind == FailureKind::Infrastructure {
            self.requeue_infra(id, failure.message);
            return;
        }
        let max = self.config.max_attempts;
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        job.failures.push((attempt, failure.message.clone()));
        if failure.retryable && (job.failures.len() as u32) < max {
            let reason = format!(
                "failed attempt {} of at most {max}: {}",
                job.failures.len(),
                failure.message
            );
            self.enqueue(id, attempt, JobEventKind::Requeued, Some(reason));
        } else {
            let reasons: Vec<String> = job
                .failures
                .iter()
                .map(|(a, m)| format!("attempt {a}: {m}"))
                .collect();
            self.set_state(
                id,
                JobState::Failed {
                    reason: reasons.join("; "),
                },
            );
            self.skip_dependents(id);
        }
    }
}

/// Whether the worker of this hello can run the job now (its backend, its
/// free slots).
fn fits(job: &Job, hello: &Hello) -> bool {
    let needs = job.planned.needs;
    needs.slots <= hello.free_slots && needs.backend.is_none_or(|b| b == hello.backend)
}
