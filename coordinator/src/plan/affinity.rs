//! The affinity part of a replicate's plan: the thetas its look-aheads
//! start from (one per target as in Algorithm 1, or one shared) with the
//! snapshots they average over, and one affinity job per source and target.

use super::*;

impl Replicate {
    /// Algorithm 1's thetas (or one shared theta) and the look-aheads.
    pub(super) fn affinity(&self, paper: &Paper, jobs: &mut Jobs) {
        let Some(a) = &paper.affinity else {
            return;
        };
        let s = &paper.scale;
        let training = self.training(paper);
        let snapshots = a.snapshots();
        // Theta at each checkpoint: its snapshots, then theta itself.
        let checkpoints = |theta: &JobId| -> Vec<ArtifactRef> {
            let mut at = Vec::new();
            for f in &a.checkpoints {
                at.push(match snapshots.iter().position(|x| x == f) {
                    Some(index) => ArtifactRef::Snapshot {
                        job: theta.clone(),
                        index: index as u32,
                    },
                    None => ArtifactRef::Output(theta.clone()),
                });
            }
            at
        };
        let lookahead = |id: JobId, theta: &JobId, source: TaskId, targets: &[TaskId]| {
            let seed = derive_seed(self.seed, &id.as_str().split('.').collect::<Vec<_>>());
            PlannedJob::new(
                id,
                JobSpec::Affinity(AffinitySpec {
                    checkpoints: checkpoints(theta),
                    source: TrainData {
                        dataset: ArtifactRef::Output(self.demos(source)),
                        demos: s.source_demos,
                    },
                    targets: targets
                        .iter()
                        .map(|&t| TrainData {
                            dataset: ArtifactRef::Output(self.demos(t)),
                            demos: s.target_demos,
                        })
                        .collect(),
                    methods: a.methods.clone(),
                    batch_size: s.batch_size,
                    numerics: training.numerics,
                    seed,
                }),
                training.needs,
            )
        };
        let theta_job = |theta: &JobId, data: &[(JobId, u32)]| {
            training.job(
                theta,
                None,
                data,
                Schedule::pretraining(paper, s.pretrain_budget()),
                None,
                &snapshots,
            )
        };
        if a.few_shot_target {
            for &target in &s.tasks {
                let theta = self.id(&["pretrain", &format!("fewshot-{target}")]);
                let data: Vec<(JobId, u32)> = s
                    .tasks
                    .iter()
                    .map(|&t| {
                        let n = if t == target {
                            s.target_demos
                        } else {
                            s.source_demos
                        };
                        (self.demos(t), n)
                    })
                    .collect();
                jobs.push(theta_job(&theta, &data));
                self.gate(
                    paper,
                    (&format!("fewshot-{target}"), &theta),
                    &s.tasks,
                    jobs,
                );
                for &source in &s.tasks {
                    jobs.push(lookahead(
                        self.affinity_job(paper, source, target),
                        &theta,
                        source,
                        &[target],
                    ));
                }
            }
        } else {
            let theta = self.pretrain(paper, &s.tasks);
            let data: Vec<(JobId, u32)> = s
                .tasks
                .iter()
                .map(|&t| (self.demos(t), s.source_demos))
                .collect();
            // Shared with a Multi of every task when there is one: the same
            // job, so its snapshots must be asked for by both or neither.
            jobs.push(theta_job(&theta, &data));
            self.gate(paper, (&set_label(paper, &s.tasks), &theta), &s.tasks, jobs);
            for &source in &s.tasks {
                jobs.push(lookahead(
                    self.affinity_job(paper, source, source),
                    &theta,
                    source,
                    &s.tasks,
                ));
            }
        }
    }
}
