//! The experiment file's parsing and checks.

use super::*;
use ata_common::protocol::jobs::{AffinityKind, AffinityMethod, Budget, LookaheadData};

/// A small paper experiment with every part.
pub(crate) const ALL: &str = r#"
name = "t"
seed = 1
[scale]
tasks = ["milk", "butter", "ketchup"]
source_demos = 5
target_demos = 2
pretrain_epochs = 1
finetune_epochs = 1
epoch_eval_trials = 0
eval_trials = 2
[transfer_matrix]
[affinity_matrix]
step_size = 0.01
[ata]
top = [1, 2]
random = 2
[lfs_demos]
demos = [2, 5]
[multitask_complement]
"#;

/// `ALL` without the affinity and the ATA arms.
fn transfer_only() -> String {
    ALL.replace(
        "[affinity_matrix]\nstep_size = 0.01\n[ata]\ntop = [1, 2]\nrandom = 2\n",
        "",
    )
}

#[test]
fn transfer_minus_lfs_reads_lfs_from_lfs_demos_without_ata() {
    let text = transfer_only() + "[analysis]\nprimary = \"transfer_minus_lfs\"\n";
    let e = Experiment::parse(&text).unwrap();
    let p = e.paper().unwrap();
    assert!(p.ata.is_none());
    assert_eq!(p.primary, Some(Primary::TransferMinusLfs));
}

fn error_of(text: &str) -> String {
    match Experiment::parse(text) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(err) => err.to_string(),
    }
}

#[test]
fn parses_every_part_with_defaults() {
    let e = Experiment::parse(ALL).unwrap();
    assert_eq!(e.seeds, [1]);
    let p = e.paper().unwrap();
    assert_eq!(p.transfer_matrix.as_ref().unwrap().competence_floor, 0.8);
    let a = p.affinity.as_ref().unwrap();
    assert!(
        matches!(
            a.methods[..],
            [AffinityMethod {
                kind: AffinityKind::Lookahead {
                    data: LookaheadData::Sampled { trajectories: 2 },
                    steps: 5,
                    ..
                },
                ..
            }]
        ),
        "the paper's k and n: {:?}",
        a.methods
    );
    assert!(a.few_shot_target, "Algorithm 1 by default");
    assert_eq!(a.checkpoints, [1.0]);
    let ata = p.ata.as_ref().unwrap();
    assert_eq!((ata.k, ata.score), (1, Score::SignSafe));
    assert_eq!(ata.method, "lookahead");
    // LIBERO's fine-tune rate and at least ten selection rollouts.
    assert_eq!(
        (p.scale.finetune_lr, p.scale.finetune_lr_min()),
        (1e-4, 1e-5)
    );
    assert_eq!(p.scale.epoch_eval_trials, 0, "as the file says");
    assert_eq!(p.scale.pretrain_budget(), Budget::Epochs(1));
    assert_eq!(p.lfs.as_ref().unwrap().epochs, 1, "scale.pretrain_epochs");
    assert_eq!(p.complement.as_ref().unwrap().target_demos, 5);
    assert_eq!(p.dataset_demos(), 5);
    let s = Experiment::parse(
            "name = \"s\"\nseeds = [3, 4]\n[synthetic]\nsources = 2\ntargets = 3\npretrain_ms = 1\nfinetune_ms = 1\n",
        )
        .unwrap();
    assert!(matches!(s.kind, ExperimentKind::Synthetic(_)));
    assert_eq!(s.seeds, [3, 4]);
}

#[test]
fn seeds_are_one_key_of_either_form() {
    let with = |line: &str| Experiment::parse(&ALL.replace("seed = 1", line));
    assert_eq!(with("seed = 7").unwrap().seeds, [7]);
    assert_eq!(with("seeds = [3, 1, 2]").unwrap().seeds, [3, 1, 2]);
    assert_eq!(
        with("seed = 1").unwrap().config.seeds,
        Some(Seeds::One(1)),
        "one seed is not a list of one"
    );
    for refused in [
        "seed = -1",
        "seeds = [1, -2]",
        "seeds = \"x\"",
        "seeds = 1.5",
    ] {
        let msg = with(refused).unwrap_err().to_string();
        assert!(msg.contains("seed"), "{refused}: {msg}");
    }
}

#[test]
fn bad_input_names_the_field() {
    let cases = [
        (
            ALL.replace("eval_trials = 2", "eval_trials = 2\nrollouts = 3"),
            "rollouts",
        ),
        // A task name is refused as it is read, pointing at its line.
        (
            ALL.replace("\"butter\"", "\"buter\""),
            "5 | tasks = [\"milk\", \"buter\"",
        ),
        (
            ALL.replace("eval_trials = 2", "eval_trials = 0"),
            "scale.eval_trials",
        ),
        (ALL.replace("name = \"t\"", "name = \"a/b\""), "name:"),
        (ALL.replace("seed = 1", "seed = \"one\""), "seed"),
        (
            ALL.replace("seed = 1", "seed = 1\nseeds = [2]"),
            "duplicate field `seeds`",
        ),
        (ALL.replace("seed = 1", "seeds = [2, 2]"), "seeds:"),
        (ALL.replace("seed = 1", ""), "seed:"),
        (ALL.replace("step_size = 0.01\n", ""), "step_size"),
        (ALL.replace("top = [1, 2]", "top = [1, 3]"), "ata.top:"),
        (ALL.replace("random = 2", "random = 0"), "ata.random:"),
        (
            ALL.replace("[affinity_matrix]\nstep_size = 0.01\n", ""),
            "ata:",
        ),
        (
            ALL.replace("demos = [2, 5]", "demos = [0]"),
            "lfs_demos.demos:",
        ),
        (
            ALL.replace("source_demos = 5", "source_demos = 1"),
            "affinity_matrix.trajectories:",
        ),
        (
            ALL.replace("[transfer_matrix]", "[transfer_matrix]\ntasks = []"),
            "tasks",
        ),
        (
            "name = \"x\"\nseed = 1\n".to_owned(),
            "[synthetic], or [scale]",
        ),
        // The primary analysis: a known name, and the sections it reads.
        (
            format!("{ALL}[analysis]\nprimary = \"ata_beats_everything\"\n"),
            "ata_minus_same_spot",
        ),
        (
            ALL.replace("[transfer_matrix]\n", "")
                + "[analysis]\nprimary = \"ata_minus_same_spot\"\n",
            "analysis.primary: \"ata_minus_same_spot\" reads [transfer_matrix]",
        ),
        (
            ALL.replace("[lfs_demos]\ndemos = [2, 5]\n", "")
                + "[analysis]\nprimary = \"lfs_most_minus_fewest\"\n",
            "analysis.primary: \"lfs_most_minus_fewest\" reads [lfs_demos]",
        ),
        (
            ALL.replace("demos = [2, 5]", "demos = [5, 5]")
                + "[analysis]\nprimary = \"lfs_most_minus_fewest\"\n",
            "at least two different",
        ),
        (
            ALL.replace("[transfer_matrix]\n", "")
                + "[analysis]\nprimary = \"transfer_minus_lfs\"\n",
            "analysis.primary: \"transfer_minus_lfs\" reads [transfer_matrix]",
        ),
        (
            transfer_only().replace("demos = [2, 5]", "demos = [5]")
                + "[analysis]\nprimary = \"transfer_minus_lfs\"\n",
            "learning from scratch on the target's 2 demos: add [ata], or 2 to [lfs_demos] demos",
        ),
        (
            format!("{ALL}[analysis]\nprimary = \"ata_minus_lfs\"\nalso = 1\n"),
            "also",
        ),
        (
            ALL.replace(
                "[scale]",
                "[synthetic]\nsources = 1\ntargets = 0\npretrain_ms = 0\nfinetune_ms = 0\n[scale]",
            ),
            "no other sections",
        ),
    ];
    for (text, expected) in cases {
        let msg = error_of(&text);
        assert!(msg.contains(expected), "{expected:?} not in {msg:?}");
    }
    let unknown = error_of(&ALL.replace("\"butter\"", "\"buter\""));
    assert!(
        unknown.contains("buter") && unknown.contains("ketchup"),
        "{unknown}"
    );
}

#[test]
fn the_primary_analysis_is_named_or_absent() {
    assert_eq!(
        Experiment::parse(ALL).unwrap().paper().unwrap().primary,
        None
    );
    for (name, primary) in [
        ("ata_minus_same_spot", Primary::AtaMinusSameSpot),
        ("ata_minus_lfs", Primary::AtaMinusLfs),
        ("ata_minus_multi", Primary::AtaMinusMulti),
        ("ata_minus_random", Primary::AtaMinusRandom),
        ("affinity_minus_layout", Primary::AffinityMinusLayout),
        ("lfs_most_minus_fewest", Primary::LfsMostMinusFewest),
        ("transfer_minus_lfs", Primary::TransferMinusLfs),
    ] {
        let e = Experiment::parse(&format!("{ALL}[analysis]\nprimary = \"{name}\"\n")).unwrap();
        assert_eq!(e.paper().unwrap().primary, Some(primary));
        assert_eq!(primary.name(), name);
    }
    // The unknown name's error lists the known ones.
    let msg = error_of(&format!("{ALL}[analysis]\nprimary = \"best\"\n"));
    for known in [
        "ata_minus_same_spot",
        "ata_minus_random",
        "affinity_minus_layout",
    ] {
        assert!(msg.contains(known), "{known} not in {msg}");
    }
}

#[test]
fn every_shipped_experiment_file_is_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let e =
                Experiment::read(&path).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
            assert!(!crate::plan::plan(&e).is_empty());
            checked += 1;
        }
    }
    assert!(checked >= 3, "{checked} experiment files");
}

/// The first `toml` block of a Markdown text, or of a `//!` doc comment.
fn toml_block(text: &str) -> String {
    let lines: Vec<&str> = text
        .lines()
        .map(|l| {
            l.strip_prefix("//! ")
                .or(l.strip_prefix("//!"))
                .unwrap_or(l)
        })
        .collect();
    let start = lines
        .iter()
        .position(|l| *l == "```toml")
        .expect("a toml block")
        + 1;
    let len = lines[start..]
        .iter()
        .position(|l| *l == "```")
        .expect("its end");
    lines[start..start + len].join("\n")
}

/// The example of docs/experiments.md as it is written, and with every
/// option it leaves commented out switched on (the several-methods form
/// instead of the single method's fields): the documented keys are the
/// parser's, and the documented values pass its checks.
#[test]
fn the_documented_experiment_examples_are_valid() {
    let doc = include_str!("../../../docs/experiments.md");
    let example = toml_block(doc);
    let as_written = Experiment::parse(&example).unwrap_or_else(|e| panic!("{e}\n{example}"));
    assert!(!crate::plan::plan(&as_written).is_empty());

    // Uncomment `# key = value` lines; drop the single method's fields
    // where the methods block takes over.
    let single = ["trajectories", "steps", "step_size", "optimizer"];
    let mut section = String::new();
    let mut every = Vec::new();
    for line in example.lines() {
        let bare = line.trim_start_matches("# ");
        let key = bare.split([' ', '=']).next().unwrap_or("");
        if bare.starts_with('[') {
            section = bare.split_whitespace().next().unwrap_or("").to_owned();
        }
        if section == "[affinity_matrix]" && single.contains(&key) && !line.starts_with('#') {
            continue;
        }
        let option = line.starts_with("# ") && (bare.contains(" = ") || bare.starts_with("[["));
        every.push(if option { bare } else { line });
    }
    let every = every.join("\n");
    let all_on = Experiment::parse(&every).unwrap_or_else(|e| panic!("{e}\n{every}"));
    let ExperimentKind::Paper(paper) = &all_on.kind else {
        panic!("a paper experiment")
    };
    assert!(paper.scale.pretrain_steps.is_some() && paper.ata.as_ref().is_some());
    assert!(!crate::plan::plan(&all_on).is_empty());

    // The module's own example.
    let module = toml_block(include_str!("mod.rs"));
    Experiment::parse(&module).unwrap_or_else(|e| panic!("{e}\n{module}"));
}

#[test]
fn libero_object_is_a_suite_and_refuses_what_it_cannot_do() {
    use ata_common::ids::SuiteName;
    let libero = ALL.replace(
        "[scale]\n",
        "[scale]\nsuite = \"libero_object\"\nrecord_rollouts = 0\n",
    );
    let e = Experiment::parse(&libero).unwrap();
    assert_eq!(e.paper().unwrap().scale.suite, SuiteName::LiberoObject);
    assert_eq!(
        Experiment::parse(ALL).unwrap().paper().unwrap().scale.suite,
        SuiteName::Lookalike
    );
    let err = error_of(&libero.replace("eval_trials = 2", "eval_trials = 51"));
    assert!(
        err.contains("scale.eval_trials") && err.contains("50 initial states"),
        "{err}"
    );
    let err = error_of(&libero.replace("record_rollouts = 0", "record_rollouts = 1"));
    assert!(err.contains("scale.record_rollouts"), "{err}");
    let err = error_of(&libero.replace("eval_trials = 2", "eval_trials = 2\nperturb = 0.1"));
    assert!(err.contains("look-alike's expert"), "{err}");
    let err = error_of(&ALL.replace("[scale]\n", "[scale]\nsuite = \"libero_90\"\n"));
    assert!(err.contains("libero_90"), "{err}");
}
