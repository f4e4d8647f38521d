//! The job graph: planning (new jobs, their checks and queue order),
//! restoring a run's finished jobs, and the one transition every job state
//! change goes through, which keeps the ready and leased indexes and the
//! open count true.

use super::*;

impl Scheduler {
    /// Takes a plan; jobs without dependencies are ready at once. The
    /// same checks as [`Self::extend`] (it is an extension of nothing).
    pub fn new(config: SchedulerConfig, plan: Vec<PlannedJob>) -> Result<Self, PlanError> {
        let mut scheduler = Self {
            config,
            jobs: BTreeMap::new(),
            ready: BTreeSet::new(),
            ready_deep: BTreeSet::new(),
            ready_long: BTreeSet::new(),
            ready_readers: BTreeMap::new(),
            ready_bare: BTreeSet::new(),
            work_left: 0,
            leased: BTreeSet::new(),
            open: 0,
            workers: BTreeMap::new(),
            effects: Vec::new(),
            stopping: false,
            arithmetic: None,
            refused: BTreeSet::new(),
        };
        scheduler.extend(plan)?;
        Ok(scheduler)
    }

    /// Adds jobs to a running plan (those the results so far made possible)
    /// and returns the ids it added: a job whose id is already planned is
    /// left alone. A new job may depend on any job, old or new; it is ready
    /// at once when its dependencies are done, skipped when one failed.
    pub fn extend(&mut self, plan: Vec<PlannedJob>) -> Result<Vec<JobId>, PlanError> {
        let fresh: Vec<PlannedJob> = plan
            .into_iter()
            .filter(|p| !self.jobs.contains_key(p.id()))
            .collect();
        let mut seen = BTreeSet::new();
        for planned in &fresh {
            if !seen.insert(planned.id().clone()) {
                return Err(PlanError::Duplicate(planned.id().clone()));
            }
        }
        for planned in &fresh {
            for dep in planned.deps() {
                if !self.jobs.contains_key(dep) && !seen.contains(dep) {
                    return Err(PlanError::MissingDep {
                        job: planned.id().clone(),
                        dep: dep.clone(),
                    });
                }
            }
        }
        // Queue order is plan order, whatever order they are added in.
        let base = self.jobs.len();
        let position: BTreeMap<JobId, usize> = fresh
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id().clone(), base + i))
            .collect();
        // New jobs only depend on earlier ones or each other: add them so
        // that every dependency comes first (what is left over when nothing
        // more can be placed is on a cycle).
        let mut ordered: Vec<PlannedJob> = Vec::with_capacity(fresh.len());
        let mut pending = fresh;
        while !pending.is_empty() {
            let placed: BTreeSet<JobId> = ordered.iter().map(|p| p.id().clone()).collect();
            let (now, later): (Vec<_>, Vec<_>) = pending.into_iter().partition(|p| {
                p.deps()
                    .iter()
                    .all(|d| self.jobs.contains_key(d) || placed.contains(d))
            });
            if now.is_empty() {
                return Err(PlanError::Cycle(later[0].id().clone()));
            }
            ordered.extend(now);
            pending = later;
        }
        let mut added = Vec::new();
        for planned in ordered {
            let id = planned.id().clone();
            for dep in planned.deps() {
                if let Some(d) = self.jobs.get_mut(dep) {
                    d.dependents.push(id.clone());
                }
            }
            let depth = planned
                .deps()
                .iter()
                .filter_map(|d| self.jobs.get(d))
                .map(|d| d.depth + 1)
                .max()
                .unwrap_or(0);
            let failed_dep = planned
                .deps()
                .iter()
                .find(|d| {
                    matches!(
                        self.jobs.get(*d).map(|j| &j.state),
                        Some(JobState::Failed { .. } | JobState::Skipped { .. })
                    )
                })
                .cloned();
            let work = work::estimate(planned.spec());
            self.jobs.insert(
                id.clone(),
                Job {
                    planned,
                    order: position[&id],
                    depth,
                    work,
                    chain: 0,
                    state: JobState::Blocked,
                    leases: 0,
                    failures: Vec::new(),
                    infra_requeues: 0,
                    dependents: Vec::new(),
                    ready_inputs: Vec::new(),
                },
            );
            // The one place a job enters the open count and the work left;
            // every change after this goes through `set_state`.
            self.open += 1;
            self.work_left += work;
            if let Some(dep) = failed_dep {
                self.set_state(&id, JobState::Skipped { because: dep });
                self.effects.push(Effect::Job(JobEvent {
                    job: id.clone(),
                    attempt: Attempt(0),
                    event: JobEventKind::Skipped,
                    worker: None,
                    reason: Some("a dependency failed".into()),
                    log: None,
                }));
            } else if self.unblocked(&id) {
                self.make_ready(&id);
            }
            added.push(id);
        }
        self.update_chains();
        Ok(added)
    }

    /// Rebuilds a run's state from its log (`ata resume`): every job with a
    /// recorded result is done again (its dependents ready), and attempt
    /// numbers go on after the last lease of the old coordinator, so a
    /// worker still running one can deliver it ([`Self::adopt`]). Call it
    /// before the first lease; returns how many jobs it marked done.
    pub fn restore(
        &mut self,
        results: &[(JobId, Attempt, WorkerId, JobOutput)],
        last_leases: &BTreeMap<JobId, u32>,
    ) -> usize {
        let mut restored = 0;
        for (id, attempt, worker, output) in results {
            let Some(job) = self.jobs.get_mut(id) else {
                continue;
            };
            if matches!(job.state, JobState::Done(_)) {
                continue;
            }
            job.leases = job.leases.max(attempt.0);
            self.set_state(
                id,
                JobState::Done(Done {
                    worker: worker.clone(),
                    attempt: *attempt,
                    output: output.clone(),
                }),
            );
            restored += 1;
        }
        for (id, leases) in last_leases {
            if let Some(job) = self.jobs.get_mut(id) {
                job.leases = job.leases.max(*leases);
            }
        }
        let unblocked: Vec<JobId> = self
            .jobs
            .keys()
            .filter(|id| self.unblocked(id))
            .cloned()
            .collect();
        for id in unblocked {
            self.make_ready(&id);
        }
        restored
    }

    /// Finished jobs that must run again because their artifacts are gone,
    /// as in a run carried to a fresh machine with its log alone: a done
    /// job goes back to waiting when a job not done yet depends on it and
    /// `has` lacks one of its artifacts, and so on up the graph (a reopened
    /// job needs its own inputs again). A done job nothing unfinished reads
    /// stays done: its result stands without its files. Call it after
    /// [`Self::restore`], before the first lease; returns the jobs reopened,
    /// in plan order.
    pub fn reopen_missing(&mut self, has: impl Fn(&ArtifactHash) -> bool) -> Vec<JobId> {
        let done = |s: &Self, id: &JobId| {
            matches!(s.jobs.get(id).map(|j| &j.state), Some(JobState::Done(_)))
        };
        let mut reopened = Vec::new();
        loop {
            let again: Vec<JobId> = self
                .jobs
                .iter()
                .filter(|(_, j)| match &j.state {
                    // Dependents first: only artifacts something still
                    // reads are looked at (and hashed).
                    JobState::Done(d) => {
                        j.dependents.iter().any(|x| !done(self, x))
                            && d.output.artifacts().into_iter().any(|h| !has(h))
                    }
                    _ => false,
                })
                .map(|(id, _)| id.clone())
                .collect();
            if again.is_empty() {
                break;
            }
            for id in &again {
                self.set_state(id, JobState::Blocked);
                for dependent in self.jobs[id].dependents.clone() {
                    if self.jobs[&dependent].state == JobState::Ready {
                        self.set_state(&dependent, JobState::Blocked);
                    }
                }
            }
            reopened.extend(again);
        }
        reopened.sort_by_key(|id| self.jobs[id].order);
        for id in &reopened {
            if self.unblocked(id) {
                self.make_ready(id);
            }
        }
        reopened
    }

    /// The one way a job changes state once planned: keeps the ready and
    /// leased indexes and the open count true to the states.
    pub(super) fn set_state(&mut self, id: &JobId, new: JobState) {
        // A job made ready is indexed by the inputs it reads (all made by
        // now), so a worker holding them finds it without a scan.
        let inputs = match (&new, self.jobs.get(id)) {
            (JobState::Ready, Some(job)) => self.resolved_inputs(job),
            _ => Vec::new(),
        };
        let Some(job) = self.jobs.get_mut(id) else {
            return;
        };
        self.work_left -= job.work_left();
        match &job.state {
            JobState::Ready => {
                self.ready.remove(&(job.order, id.clone()));
                self.ready_deep
                    .remove(&(std::cmp::Reverse(job.depth), job.order, id.clone()));
                self.ready_long.remove(&job.long_key(id));
                let key = (job.order, id.clone());
                if job.ready_inputs.is_empty() {
                    self.ready_bare.remove(&key);
                }
                for hash in std::mem::take(&mut job.ready_inputs) {
                    if let Some(readers) = self.ready_readers.get_mut(&hash) {
                        readers.remove(&key);
                        if readers.is_empty() {
                            self.ready_readers.remove(&hash);
                        }
                    }
                }
            }
            JobState::Leased(_) => {
                self.leased.remove(id);
            }
            _ => {}
        }
        match &new {
            JobState::Ready => {
                self.ready.insert((job.order, id.clone()));
                self.ready_deep
                    .insert((std::cmp::Reverse(job.depth), job.order, id.clone()));
                self.ready_long.insert(job.long_key(id));
                if inputs.is_empty() {
                    self.ready_bare.insert((job.order, id.clone()));
                }
                for hash in &inputs {
                    self.ready_readers
                        .entry(hash.clone())
                        .or_default()
                        .insert((job.order, id.clone()));
                }
                job.ready_inputs = inputs;
            }
            JobState::Leased(_) => {
                self.leased.insert(id.clone());
            }
            _ => {}
        }
        match (job.state.is_open(), new.is_open()) {
            (true, false) => self.open -= 1,
            (false, true) => self.open += 1,
            _ => {}
        }
        job.state = new;
        self.work_left += job.work_left();
    }

    /// Blocked, and every dependency done: it can be made ready.
    pub(super) fn unblocked(&self, id: &JobId) -> bool {
        self.unblocked_once(id, None)
    }

    /// Blocked, and every dependency done but `pending` (whose result is
    /// on its way): ready once that one is.
    pub(super) fn unblocked_once(&self, id: &JobId, pending: Option<&JobId>) -> bool {
        self.jobs.get(id).is_some_and(|j| {
            j.state == JobState::Blocked
                && j.planned.deps().iter().all(|d| {
                    Some(d) == pending
                        || matches!(self.jobs.get(d).map(|x| &x.state), Some(JobState::Done(_)))
                })
        })
    }

    pub(super) fn make_ready(&mut self, id: &JobId) {
        self.enqueue(id, Attempt(0), JobEventKind::Ready, None);
    }

    /// Puts a job in the ready queue and records why (`Ready` the first
    /// time, `Requeued` after a failed or lost attempt).
    pub(super) fn enqueue(
        &mut self,
        id: &JobId,
        attempt: Attempt,
        event: JobEventKind,
        reason: Option<String>,
    ) {
        if self.jobs.contains_key(id) {
            self.set_state(id, JobState::Ready);
            self.effects.push(Effect::Job(JobEvent {
                job: id.clone(),
                attempt,
                event,
                worker: None,
                reason,
                log: None,
            }));
        }
    }

    pub(super) fn skip_dependents(&mut self, failed: &JobId) {
        let mut stack = vec![failed.clone()];
        while let Some(id) = stack.pop() {
            let dependents = self
                .jobs
                .get(&id)
                .map(|j| j.dependents.clone())
                .unwrap_or_default();
            for dependent in dependents {
                if self.jobs.get(&dependent).is_some_and(|j| j.state.is_open()) {
                    self.set_state(
                        &dependent,
                        JobState::Skipped {
                            because: failed.clone(),
                        },
                    );
                    self.effects.push(Effect::Job(JobEvent {
                        job: dependent.clone(),
                        attempt: Attempt(0),
                        event: JobEventKind::Skipped,
                        worker: None,
                        reason: Some(format!("{failed} failed")),
                        log: None,
                    }));
                    stack.push(dependent);
                }
            }
        }
    }
}
