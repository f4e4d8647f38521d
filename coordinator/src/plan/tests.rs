use super::*;
use crate::scheduler::{Scheduler, SchedulerConfig};
use ata_common::protocol::jobs::{AffinityEntry, Sampling};

fn parse(text: &str) -> Experiment {
    Experiment::parse(text).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

fn experiment(tasks: &[&str], parts: &str) -> Experiment {
    let list: Vec<String> = tasks.iter().map(|t| format!("{t:?}")).collect();
    parse(&format!(
        "name = \"t\"\nseed = 3\n[scale]\ntasks = [{}]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nfinetune_epochs = 1\nepoch_eval_trials = 2\neval_trials = 4\n{parts}",
        list.join(", ")
    ))
}

fn task(name: &str) -> TaskId {
    TaskId::parse(name).unwrap()
}

fn count(jobs: &[PlannedJob], prefix: &str) -> usize {
    jobs.iter()
        .filter(|j| j.id().as_str().starts_with(prefix))
        .count()
}

fn deps_of<'a>(jobs: &'a [PlannedJob], id: &str) -> Vec<&'a str> {
    jobs.iter()
        .find(|j| j.id().as_str() == id)
        .unwrap_or_else(|| panic!("no job {id}"))
        .deps()
        .iter()
        .map(JobId::as_str)
        .collect()
}

#[test]
fn transfer_matrix_shares_datasets_and_pretraining() {
    let e = experiment(&["milk", "butter", "ketchup"], "[transfer_matrix]\n");
    let jobs = plan(&e);
    let n = 3;
    assert_eq!(count(&jobs, "demos."), n);
    assert_eq!(count(&jobs, "pretrain."), n);
    assert_eq!(count(&jobs, "finetune."), n * n);
    // Every cell, and each source's own task before fine-tuning.
    assert_eq!(count(&jobs, "eval."), n * n + n);
    assert_eq!(deps_of(&jobs, "eval.pre-milk.milk"), ["pretrain.milk"]);
    assert_eq!(
        deps_of(&jobs, "finetune.milk.butter"),
        ["pretrain.milk", "demos.butter"]
    );
    // The fine-tune's own rate, selection from the file's epoch_eval_trials.
    let finetune = jobs
        .iter()
        .find(|j| j.id().as_str() == "finetune.milk.butter")
        .unwrap();
    let JobSpec::Train(t) = &finetune.spec() else {
        panic!()
    };
    assert_eq!((t.lr, t.lr_min), (1e-4, 1e-5), "LIBERO's fine-tune rate");
    assert_eq!(t.epoch_eval.as_ref().map(|e| e.trials), Some(2));
    let pre = jobs
        .iter()
        .find(|j| j.id().as_str() == "pretrain.milk")
        .unwrap();
    let JobSpec::Train(p) = &pre.spec() else {
        panic!()
    };
    assert_eq!((p.lr, p.budget), (1e-3, Budget::Epochs(1)));
    Scheduler::new(SchedulerConfig::default(), jobs.clone()).unwrap();
    assert_eq!(jobs, plan(&e), "same experiment, same plan");
}

#[test]
fn affinity_plans_algorithm_one_or_a_shared_theta() {
    let tasks = ["milk", "butter", "ketchup"];
    let e = experiment(&tasks, "[affinity_matrix]\nstep_size = 0.01\n");
    let jobs = plan(&e);
    // Algorithm 1: a theta per target (the target at its few demos), and a
    // look-ahead per (source, target).
    assert_eq!(count(&jobs, "pretrain.fewshot-"), 3);
    assert_eq!(count(&jobs, "affinity."), 9);
    let theta = jobs
        .iter()
        .find(|j| j.id().as_str() == "pretrain.fewshot-butter")
        .unwrap();
    let JobSpec::Train(t) = &theta.spec() else {
        panic!()
    };
    let demos: Vec<u32> = t.data.iter().map(|d| d.demos).collect();
    assert_eq!(demos, [5, 2, 5], "the target with only its few demos");
    let look = jobs
        .iter()
        .find(|j| j.id().as_str() == "affinity.milk.butter")
        .unwrap();
    let JobSpec::Affinity(a) = &look.spec() else {
        panic!()
    };
    assert_eq!(
        a.checkpoints,
        [ArtifactRef::Output(
            JobId::from_parts(&["pretrain", "fewshot-butter"]).unwrap()
        )]
    );
    assert_eq!(a.targets.len(), 1);
    // The look-ahead measures the target's loss on its few demos too: no
    // input of butter's affinity sees more of butter than its budget.
    assert_eq!(a.targets[0].demos, 2);
    assert_eq!(a.source.demos, 5);
    assert_eq!(a.methods.len(), 1);
    assert!(matches!(
        a.methods[0].kind,
        ata_common::protocol::jobs::AffinityKind::Lookahead {
            data: ata_common::protocol::jobs::LookaheadData::Sampled { trajectories: 2 },
            steps: 5,
            ..
        }
    ));
    Scheduler::new(SchedulerConfig::default(), jobs).unwrap();

    let shared = experiment(
        &tasks,
        "[affinity_matrix]\nstep_size = 0.01\nfew_shot_target = false\n",
    );
    let jobs = plan(&shared);
    let ids: Vec<&str> = jobs.iter().map(|j| j.id().as_str()).collect();
    assert_eq!(
        ids,
        [
            "demos.milk",
            "demos.butter",
            "demos.ketchup",
            "pretrain.milk-butter-ketchup",
            "affinity.milk",
            "affinity.butter",
            "affinity.ketchup"
        ]
    );
    let JobSpec::Affinity(row) = &jobs[5].spec() else {
        panic!()
    };
    assert_eq!(row.targets.len(), 3);
    Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
}

/// Affinity outputs for a replicate where `score(source, target)` is the
/// sign-safe score and the paper's is its negative (a negative loss).
fn affinity_outputs(
    e: &Experiment,
    score: impl Fn(&str, &str) -> f64,
) -> BTreeMap<JobId, JobOutput> {
    let paper = e.paper().unwrap();
    let mut outputs = BTreeMap::new();
    for rep in Replicate::all(e) {
        for &s in &paper.scale.tasks {
            for &t in &paper.scale.tasks {
                let id = rep.affinity_job(paper, s, t);
                let score = score(s.as_str(), t.as_str());
                let entry = AffinityEntry {
                    method: "lookahead".into(),
                    target: t,
                    loss_before: -10.0,
                    loss_after: Some(-10.0 - 10.0 * score),
                    paper: -score,
                    sign_safe: score,
                    linearity: None,
                };
                match outputs.entry(id).or_insert_with(|| JobOutput::Affinity {
                    source: s,
                    row: Vec::new(),
                }) {
                    JobOutput::Affinity { row, .. } => row.push(entry),
                    _ => unreachable!(),
                }
            }
        }
    }
    outputs
}

#[test]
fn ata_arms_follow_the_affinity() {
    let tasks = ["milk", "butter", "ketchup", "cream_cheese"];
    let e = experiment(
        &tasks,
        "[affinity_matrix]\nstep_size = 0.01\n[ata]\nk = 1\ntop = [1, 2]\nrandom = 2\n",
    );
    let jobs = plan(&e);
    // Static: datasets, 4 thetas + 16 look-aheads, and per target LFS
    // (train, eval), Multi and Random-2 (fine-tune, eval each), with one
    // pre-training per distinct source set.
    let rep = &Replicate::all(&e)[0];
    let paper = e.paper().unwrap();
    let sets: BTreeSet<String> = tasks
        .iter()
        .flat_map(|t| {
            [
                set_label(paper, &others(paper, task(t))),
                set_label(paper, &rep.random_sources(paper, 2, task(t))),
            ]
        })
        .collect();
    assert_eq!(count(&jobs, "eval."), 4 * 3);
    assert_eq!(count(&jobs, "finetune."), 4 * 2);
    assert_eq!(count(&jobs, "pretrain."), 4 + sets.len());
    assert_eq!(jobs.len(), 4 + 4 + 16 + 4 * 6 + sets.len());
    assert!(jobs.iter().any(|j| j.id().as_str() == "eval.lfs-2.milk"));
    assert_eq!(
        deps_of(&jobs, "pretrain.butter-ketchup-cream_cheese"),
        ["demos.butter", "demos.ketchup", "demos.cream_cheese"],
        "Multi: every other task"
    );
    assert!(
        follow_up(&e, &BTreeMap::new()).is_empty(),
        "no affinity yet"
    );

    // Similarity by a fixed order: cream_cheese > ketchup > butter > milk
    // as sources, whatever the target.
    let rank = |s: &str| tasks.iter().position(|t| *t == s).unwrap() as f64;
    let outputs = affinity_outputs(&e, |s, _| rank(s));
    let ranked = rep
        .ranked_sources(paper, "lookahead", Score::SignSafe, &outputs)
        .unwrap();
    assert_eq!(ranked[0], ["cream_cheese", "ketchup", "butter"]);
    assert_eq!(ranked[3], ["ketchup", "butter", "milk"]);
    let by_paper = rep
        .ranked_sources(paper, "lookahead", Score::Paper, &outputs)
        .unwrap();
    assert_eq!(
        by_paper[0],
        ["butter", "ketchup", "cream_cheese"],
        "the flipped order"
    );

    let more = follow_up(&e, &outputs);
    let ids: BTreeSet<&str> = more.iter().map(|j| j.id().as_str()).collect();
    // Top-1 of milk: cream_cheese, fine-tuned on milk; Top-2 of milk:
    // ketchup and cream_cheese.
    assert!(ids.contains("eval.cream_cheese.milk"), "{ids:?}");
    assert!(ids.contains("eval.ketchup-cream_cheese.milk"), "{ids:?}");
    assert_eq!(
        deps_of(&more, "pretrain.ketchup-cream_cheese"),
        ["demos.ketchup", "demos.cream_cheese"]
    );
    // Idempotent, and accepted by a running scheduler on top of the plan.
    assert_eq!(more, follow_up(&e, &outputs));
    let mut s = Scheduler::new(SchedulerConfig::default(), jobs.clone()).unwrap();
    let added = s.extend(more.clone()).unwrap();
    let already: BTreeSet<&JobId> = jobs.iter().map(|j| j.id()).collect();
    assert_eq!(
        added.len(),
        more.iter().filter(|j| !already.contains(j.id())).count()
    );
    assert!(s.extend(more).unwrap().is_empty(), "nothing twice");
    s.assert_consistent();
}

#[test]
fn a_top_one_arm_is_the_transfer_cell() {
    let tasks = ["milk", "butter", "ketchup"];
    let e = experiment(
        &tasks,
        "[transfer_matrix]\n[affinity_matrix]\nstep_size = 0.01\n[ata]\ntop = [1, 2]\nrandom = 1\n",
    );
    let jobs = plan(&e);
    let ids: BTreeSet<&JobId> = jobs.iter().map(|j| j.id()).collect();
    let outputs = affinity_outputs(&e, |s, t| if s == t { 1.0 } else { 0.5 });
    // With three tasks, Top-1 is a transfer cell and Top-2 is Multi: the
    // follow-up adds nothing new.
    for job in follow_up(&e, &outputs) {
        assert!(ids.contains(job.id()), "{} is new", job.id());
    }
}

#[test]
fn every_part_together_and_seeds() {
    let parts = "[transfer_matrix]\n[affinity_matrix]\nstep_size = 0.01\n[ata]\ntop = [1, 2]\nrandom = 2\n[lfs_demos]\ndemos = [2, 5]\n[multitask_complement]\n";
    let e = experiment(&["milk", "butter", "ketchup"], parts);
    let jobs = plan(&e);
    // 3 datasets; 3 thetas + 9 look-aheads; transfer 3 + 9 + 9; per
    // target LFS-2 (2) and Multi (3; Random-2 is Multi with 3 tasks);
    // LFS-5 (2); the complement's fine-tune and evaluation (2, with LFS-5
    // and Multi's pre-training shared).
    // 3 competence evaluations.
    assert_eq!(jobs.len(), 3 + 12 + 21 + 3 + 3 * 5 + 3 * 2 + 3 * 2);
    assert_eq!(
        deps_of(&jobs, "finetune.full-butter-ketchup.milk"),
        ["pretrain.butter-ketchup", "demos.milk"]
    );
    let JobSpec::Demos(d) = &jobs[0].spec() else {
        panic!()
    };
    assert_eq!(d.count, 5, "the most any part reads");
    Scheduler::new(SchedulerConfig::default(), jobs.clone()).unwrap();

    let two = parse(&e.text.replace("seed = 3", "seeds = [3, 4]"));
    let both = plan(&two);
    assert_eq!(both.len(), 2 * jobs.len());
    assert!(both.iter().all(|j| j.id().as_str().starts_with("seed-")));
    let first: Vec<&str> = both[..jobs.len()]
        .iter()
        .map(|j| j.id().as_str().strip_prefix("seed-3.").unwrap())
        .collect();
    let single: Vec<&str> = jobs.iter().map(|j| j.id().as_str()).collect();
    assert_eq!(first, single, "the same graph per seed");
    Scheduler::new(SchedulerConfig::default(), both).unwrap();
}

#[test]
fn synthetic_plan_shape() {
    let e = parse(
        "name = \"s\"\nseed = 0\n[synthetic]\nsources = 10\ntargets = 10\npretrain_ms = 1\nfinetune_ms = 1\n",
    );
    let jobs = plan(&e);
    assert_eq!(jobs.len(), 110);
    assert!(jobs[10..].iter().all(|j| j.deps().len() == 1));
    Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
}

#[test]
fn step_budgets_equal_epoch_multi_and_snapshots() {
    let tasks = ["milk", "butter", "ketchup"];
    let parts = "[affinity_matrix]\nfew_shot_target = false\ncheckpoints = [0.5, 1.0]\n[[affinity_matrix.methods]]\nname = \"cos\"\nkind = \"cosine\"\ntrajectories = 0\n[ata]\ntop = [1]\nrandom = 1\nmulti_equal_epochs = true\n";
    let text = format!(
        "name = \"t\"\nseed = 3\n[scale]\ntasks = [{}]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 4\npretrain_steps = 300\nfinetune_epochs = 3\nfinetune_lr = 0.0002\nfinetune_lr_min = 0.0002\nselection_points = 2\nsampling = \"low_noise\"\neval_trials = 4\n{parts}",
        tasks.map(|t| format!("{t:?}")).join(", ")
    );
    let e = Experiment::parse(&text).unwrap();
    let jobs = plan(&e);
    let train = |id: &str| {
        let job = jobs
            .iter()
            .find(|j| j.id().as_str() == id)
            .unwrap_or_else(|| panic!("no {id}"));
        match &job.spec() {
            JobSpec::Train(t) => t.clone(),
            other => panic!("{other:?}"),
        }
    };
    // Every pre-training at the step budget, whatever its data size.
    assert_eq!(train("pretrain.butter-ketchup").budget, Budget::Steps(300));
    // The equal-epoch Multi: pretrain_epochs on the others.
    assert_eq!(
        train("pretrain.ep-butter-ketchup").budget,
        Budget::Epochs(4)
    );
    assert!(
        jobs.iter()
            .any(|j| j.id().as_str() == "eval.ep-butter-ketchup.milk")
    );
    // A constant fine-tune rate, candidates at two points (and epoch 0),
    // acting low-noise; the evaluation acts the same way.
    let f = train("finetune.ep-butter-ketchup.milk");
    assert_eq!((f.lr, f.lr_min, f.budget), (2e-4, 2e-4, Budget::Epochs(3)));
    let sel = f.epoch_eval.unwrap();
    assert_eq!(
        (sel.trials, sel.points, sel.sampling),
        (10, 2, Sampling::LowNoise)
    );
    // The shared theta keeps its half-way snapshot; the look-ahead reads it
    // and theta itself.
    assert_eq!(train("pretrain.milk-butter-ketchup").snapshots, [0.5]);
    let look = jobs
        .iter()
        .find(|j| j.id().as_str() == "affinity.milk")
        .unwrap();
    let JobSpec::Affinity(a) = &look.spec() else {
        panic!()
    };
    let theta = JobId::from_parts(&["pretrain", "milk-butter-ketchup"]).unwrap();
    assert_eq!(
        a.checkpoints,
        [
            ArtifactRef::Snapshot {
                job: theta.clone(),
                index: 0
            },
            ArtifactRef::Output(theta)
        ]
    );
    Scheduler::new(SchedulerConfig::default(), jobs).unwrap();
    // Fields that make no sense together are refused, naming the field.
    let bad = text.replace("pretrain_steps = 300\n", "");
    let err = Experiment::parse(&bad).unwrap_err().to_string();
    assert!(err.contains("ata.multi_equal_epochs"), "{err}");
    let bad = text.replace("checkpoints = [0.5, 1.0]", "checkpoints = [1.0, 0.5]");
    let err = Experiment::parse(&bad).unwrap_err().to_string();
    assert!(err.contains("affinity_matrix.checkpoints"), "{err}");
    let bad = text.replace("random = 1\n", "random = 1\nmethod = \"nope\"\n");
    let err = Experiment::parse(&bad).unwrap_err().to_string();
    assert!(err.contains("ata.method") && err.contains("cos"), "{err}");
}

#[test]
fn learner_options_reach_every_job_and_their_defaults_are_not_written() {
    let text = "name = \"t\"\nseed = 3\n[scale]\ntasks = [\"milk\", \"butter\"]\nsource_demos = 5\ntarget_demos = 2\npretrain_epochs = 1\nfinetune_epochs = 1\neval_trials = 4\nchunk = 10\n[transfer_matrix]\n";
    let trains: Vec<TrainSpec> = plan(&parse(text))
        .into_iter()
        .filter_map(|j| match j.spec() {
            JobSpec::Train(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(trains.len(), 2 + 4);
    assert!(trains.iter().all(|t| t.chunk == 10));
    // Without them, one action per step, no padding, the waiting expert,
    // and the specs' JSON is what it was before these options existed
    // (plans of old experiment files unchanged).
    let plain = experiment(&["milk", "butter"], "[transfer_matrix]\n");
    for job in plan(&plain) {
        let json = serde_json::to_string(&job.spec()).unwrap();
        for field in [
            "chunk",
            "pad_start",
            "relative_objects",
            "gripper_head",
            "ema",
            "grasp",
            "switches",
            "perturb",
            "min_std",
            "instructions",
        ] {
            assert!(!json.contains(field), "{json}");
        }
        if let JobSpec::Train(t) = &job.spec() {
            assert_eq!(t.chunk, 1);
        }
    }
    // The learner's other options reach their jobs the same way.
    let more = text.replace(
        "chunk = 10\n",
        "chunk = 10\npad_start = true\nrelative_objects = true\ngripper_head = true\nema = 0.999\nmin_std = 0.05\ninstructions = \"minilm\"\ngrasp = \"settle\"\nswitches = \"in_motion\"\nperturb = 0.5\n",
    );
    for job in plan(&parse(&more)) {
        match &job.spec() {
            JobSpec::Train(t) => assert!(
                t.pad_start
                    && t.relative_objects
                    && t.gripper_head
                    && t.ema == Some(0.999)
                    && t.min_std == Some(0.05)
                    && t.instructions == ata_common::protocol::jobs::Instructions::Minilm,
                "{}",
                job.id()
            ),
            JobSpec::Demos(d) => {
                assert_eq!(d.grasp, ata_common::protocol::jobs::GraspRule::Settle);
                assert_eq!(d.switches, ata_common::protocol::jobs::Switches::InMotion);
                assert_eq!(d.perturb, 0.5);
            }
            _ => {}
        }
    }
    let err = Experiment::parse(&text.replace("chunk = 10", "chunk = 0"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("scale.chunk"), "{err}");
    let err = Experiment::parse(&text.replace("chunk = 10", "ema = 1.0"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("scale.ema"), "{err}");
    for (bad, field) in [
        ("min_std = 0.0", "scale.min_std"),
        ("min_std = 1.0", "scale.min_std"),
        ("perturb = -0.1", "scale.perturb"),
        ("perturb = 1.5", "scale.perturb"),
    ] {
        let err = Experiment::parse(&text.replace("chunk = 10", bad))
            .unwrap_err()
            .to_string();
        assert!(err.contains(field), "{bad}: {err}");
    }
}

/// Training and affinity jobs carry the experiment's numerics (this build's
/// newest unless a resume or `--numerics` says otherwise), and evaluations
/// too from numerics 6; numerics 1 is not written, so those specs are the
/// bytes the builds before it planned, and a run of numerics 5 plans its
/// evaluations as the builds of numerics 5 did (numerics 1).
#[test]
fn training_affinity_and_evaluation_jobs_carry_the_numerics() {
    let mut e = experiment(
        &["milk", "butter"],
        "[transfer_matrix]\n[affinity_matrix]\nstep_size = 1e-6\n",
    );
    let kinds = |jobs: &[PlannedJob]| -> Vec<Option<Numerics>> {
        jobs.iter().map(|j| j.spec().numerics()).collect()
    };
    let newest = plan(&e);
    assert!(
        newest
            .iter()
            .any(|j| matches!(j.spec(), JobSpec::Affinity(_)))
    );
    assert!(Numerics::CURRENT >= Numerics(6));
    for (job, numerics) in newest.iter().zip(kinds(&newest)) {
        match job.spec() {
            JobSpec::Train(_) | JobSpec::Affinity(_) | JobSpec::Evaluate(_) => {
                assert_eq!(numerics, Some(Numerics::CURRENT), "{}", job.id());
            }
            _ => assert_eq!(numerics, None, "{}", job.id()),
        }
    }
    e.numerics = Numerics(5);
    for job in plan(&e) {
        match job.spec() {
            JobSpec::Evaluate(spec) => assert_eq!(spec.numerics, Numerics::FIRST),
            JobSpec::Train(_) | JobSpec::Affinity(_) => {
                assert_eq!(job.spec().numerics(), Some(Numerics(5)));
            }
            _ => {}
        }
    }
    e.numerics = Numerics::FIRST;
    for job in plan(&e) {
        let json = serde_json::to_string(job.spec()).unwrap();
        assert!(!json.contains("numerics"), "{json}");
        if let Some(n) = job.spec().numerics() {
            assert_eq!(n, Numerics::FIRST);
        }
    }
}

/// `multitask_gate`: every pre-training on two or more tasks, and every
/// theta, is evaluated on each of its own tasks before fine-tuning; single
/// sources keep the transfer matrix's gate alone; without the key the plan
/// is what it always was.
#[test]
fn the_multitask_gate_evaluates_every_set_on_its_tasks() {
    let tasks = ["milk", "butter", "ketchup"];
    let parts =
        "[transfer_matrix]\n[affinity_matrix]\nstep_size = 0.01\n[ata]\ntop = [1, 2]\nrandom = 2\n";
    let without = plan(&experiment(&tasks, parts));
    let e = parse(&experiment(&tasks, parts).text.replace(
        "eval_trials = 4\n",
        "eval_trials = 4\nmultitask_gate = true\n",
    ));
    let with = plan(&e);
    // Three thetas on all three tasks, three Multi sets (each the other
    // two, and with two of two the Random-2 sets are the same sets) on
    // their two tasks: 9 + 6 gate evaluations.
    assert_eq!(with.len(), without.len() + 15);
    assert_eq!(count(&with, "eval.pre-fewshot-"), 9);
    assert_eq!(
        deps_of(&with, "eval.pre-fewshot-butter.milk"),
        ["pretrain.fewshot-butter"]
    );
    assert_eq!(
        deps_of(&with, "eval.pre-milk-ketchup.ketchup"),
        ["pretrain.milk-ketchup"]
    );
    let gate = with
        .iter()
        .find(|j| j.id().as_str() == "eval.pre-milk-ketchup.milk")
        .unwrap();
    let JobSpec::Evaluate(spec) = gate.spec() else {
        panic!()
    };
    assert_eq!((spec.task, spec.trials), (task("milk"), 4));
    for job in &without {
        assert!(with.contains(job), "{} changed", job.id());
    }
    // Top-2 of three tasks is Multi's set: its gate is planned once.
    let rep = &Replicate::all(&e)[0];
    let paper = e.paper().unwrap();
    let mut outputs = BTreeMap::new();
    for s in tasks.map(task) {
        for t in tasks.map(task) {
            let entry = AffinityEntry {
                method: "lookahead".into(),
                target: t,
                loss_before: 1.0,
                loss_after: Some(0.5),
                paper: 0.5,
                sign_safe: 0.5,
                linearity: None,
            };
            outputs.insert(
                rep.affinity_job(paper, s, t),
                JobOutput::Affinity {
                    source: s,
                    row: vec![entry],
                },
            );
        }
    }
    let more = follow_up(&e, &outputs);
    assert!(
        more.iter()
            .all(|j| !j.id().as_str().starts_with("eval.pre-") || with.contains(j)),
        "the follow-ups' gates are the planned sets'"
    );
}
