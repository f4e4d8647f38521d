//! An experiment file checked section by section into its checked form.
//! Each `[section]` has its own check; every refusal is an
//! [`ExperimentError::Invalid`] naming the field, so a user reads which
//! line to change, and nothing of a refused file runs.

use ata_common::ids::{SuiteName, TaskId, is_key_chunk};
use ata_common::protocol::jobs::{
    AffinityKind, AffinityLoss, AffinityMethod, GraspRule, LookaheadData, ParamSubset, Switches,
};

use super::ExperimentError;
use super::checked::{Affinity, Ata, Complement, ExperimentKind, Lfs, Paper};
use super::file::{
    AffinityMatrix, AtaConfig, ExperimentConfig, LfsDemos, LossName, MethodConfig, MethodKind,
    MultitaskComplement, Primary, Scale, Seeds, SyntheticConfig, TransferMatrix,
};

fn invalid(field: &'static str, message: impl Into<String>) -> ExperimentError {
    ExperimentError::Invalid {
        field,
        message: message.into(),
    }
}

/// The parts of the paper an experiment file names, as section names.
const PARTS: &str =
    "[transfer_matrix], [affinity_matrix], [ata], [lfs_demos], [multitask_complement]";

impl ExperimentConfig {
    /// The checked experiment and its seeds, or the first field refused.
    pub(super) fn check(&self) -> Result<(ExperimentKind, Vec<u64>), ExperimentError> {
        if !is_key_chunk(&self.name) || self.name.contains('.') {
            return Err(invalid(
                "name",
                format!(
                    "{:?} must be letters, digits, `_` or `-` (it names the run directory and bus keys)",
                    self.name
                ),
            ));
        }
        if self.scheduler.max_attempts == Some(0) {
            return Err(invalid("scheduler.max_attempts", "must be at least 1"));
        }
        let seeds = check_seeds(self.seeds.as_ref())?;
        let parts: Vec<&'static str> = [
            self.transfer_matrix.as_ref().map(|_| "transfer_matrix"),
            self.affinity_matrix.as_ref().map(|_| "affinity_matrix"),
            self.ata.as_ref().map(|_| "ata"),
            self.lfs_demos.as_ref().map(|_| "lfs_demos"),
            self.multitask_complement
                .as_ref()
                .map(|_| "multitask_complement"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if let Some(s) = &self.synthetic {
            if let Some(other) = parts
                .first()
                .copied()
                .or(self.scale.as_ref().map(|_| "scale"))
                .or(self.analysis.as_ref().map(|_| "analysis"))
            {
                return Err(invalid(
                    other,
                    "a [synthetic] experiment has no other sections",
                ));
            }
            check_synthetic(s)?;
            return Ok((ExperimentKind::Synthetic(s.clone()), seeds));
        }
        let Some(scale) = &self.scale else {
            return Err(match parts.first() {
                Some(part) => invalid(
                    "scale",
                    format!("[{part}] needs a [scale] section (tasks and scales)"),
                ),
                None => invalid(
                    "scale",
                    format!(
                        "the file names no experiment: add [synthetic], or [scale] and at least one of {PARTS}"
                    ),
                ),
            });
        };
        if parts.is_empty() {
            return Err(invalid(
                "scale",
                format!("[scale] alone runs nothing: add at least one of {PARTS}"),
            ));
        }
        check_scale(scale)?;
        let affinity = self
            .affinity_matrix
            .as_ref()
            .map(|a| check_affinity(a, scale))
            .transpose()?;
        let ata = match (&self.ata, &affinity) {
            (Some(ata), Some(affinity)) => Some(check_ata(ata, affinity, scale)?),
            (Some(_), None) => {
                return Err(invalid(
                    "ata",
                    "needs [affinity_matrix]: its arms pick sources by affinity",
                ));
            }
            (None, _) => None,
        };
        if let Some(t) = &self.transfer_matrix {
            check_transfer(t)?;
        }
        let primary = self.analysis.as_ref().map(|a| a.primary);
        if let Some(p) = primary {
            check_primary(p, self, scale)?;
        }
        let paper = Paper {
            scale: scale.clone(),
            transfer_matrix: self.transfer_matrix.clone(),
            affinity,
            ata,
            lfs: self
                .lfs_demos
                .as_ref()
                .map(|l| check_lfs(l, scale))
                .transpose()?,
            complement: self
                .multitask_complement
                .as_ref()
                .map(|c| check_complement(c, scale))
                .transpose()?,
            primary,
        };
        Ok((ExperimentKind::Paper(Box::new(paper)), seeds))
    }
}

/// The sections a primary analysis reads are in the file.
fn check_primary(
    primary: Primary,
    file: &ExperimentConfig,
    scale: &Scale,
) -> Result<(), ExperimentError> {
    let needs: &[(&str, bool)] = match primary {
        Primary::AtaMinusLfs | Primary::AtaMinusMulti | Primary::AtaMinusRandom => {
            &[("ata", file.ata.is_some())]
        }
        Primary::AtaMinusSameSpot | Primary::AffinityMinusLayout => &[
            ("ata", file.ata.is_some()),
            ("transfer_matrix", file.transfer_matrix.is_some()),
        ],
        Primary::LfsMostMinusFewest => {
            let counts = file.lfs_demos.as_ref().map_or(0, |l| {
                let mut d = l.demos.clone();
                d.sort_unstable();
                d.dedup();
                d.len()
            });
            if file.lfs_demos.is_some() && counts < 2 {
                return Err(invalid(
                    "analysis.primary",
                    "\"lfs_most_minus_fewest\" compares two demo counts: give [lfs_demos] demos at least two different ones",
                ));
            }
            &[("lfs_demos", file.lfs_demos.is_some())]
        }
        Primary::TransferMinusLfs => {
            // LFS at the few-shot budget: planned by [ata], or by
            // [lfs_demos] when its counts hold the target's.
            let budget = scale.target_demos;
            let lfs = file.ata.is_some()
                || file
                    .lfs_demos
                    .as_ref()
                    .is_some_and(|l| l.demos.contains(&budget));
            if file.transfer_matrix.is_some() && !lfs {
                return Err(invalid(
                    "analysis.primary",
                    format!(
                        "\"transfer_minus_lfs\" compares with learning from scratch on the target's {budget} demos: add [ata], or {budget} to [lfs_demos] demos"
                    ),
                ));
            }
            &[("transfer_matrix", file.transfer_matrix.is_some())]
        }
    };
    match needs.iter().find(|(_, present)| !present) {
        Some((section, _)) => Err(invalid(
            "analysis.primary",
            format!(
                "{:?} reads [{section}]: add it, or name another primary analysis",
                primary.name()
            ),
        )),
        None => Ok(()),
    }
}

/// `seed = N` or `seeds = [..]`: given, no seed twice.
fn check_seeds(seeds: Option<&Seeds>) -> Result<Vec<u64>, ExperimentError> {
    let Some(seeds) = seeds else {
        return Err(invalid(
            "seed",
            "missing: give `seed = N` or `seeds = [..]`",
        ));
    };
    let seeds = seeds.as_slice();
    if seeds.is_empty() {
        return Err(invalid("seeds", "needs at least one seed"));
    }
    if let Some(i) = (1..seeds.len()).find(|&i| seeds[..i].contains(&seeds[i])) {
        return Err(invalid("seeds", format!("{} is listed twice", seeds[i])));
    }
    Ok(seeds.to_vec())
}

fn check_synthetic(s: &SyntheticConfig) -> Result<(), ExperimentError> {
    if s.sources == 0 {
        return Err(invalid("synthetic.sources", "must be at least 1"));
    }
    Ok(())
}

fn check_transfer(t: &TransferMatrix) -> Result<(), ExperimentError> {
    if !(0.0..=1.0).contains(&t.competence_floor) {
        return Err(invalid(
            "transfer_matrix.competence_floor",
            format!("{} is not a success rate in [0, 1]", t.competence_floor),
        ));
    }
    Ok(())
}

/// `[lfs_demos]` with its epochs defaulted to pre-training's.
fn check_lfs(l: &LfsDemos, scale: &Scale) -> Result<Lfs, ExperimentError> {
    if l.demos.is_empty() || l.demos.contains(&0) {
        return Err(invalid(
            "lfs_demos.demos",
            "needs demo counts of at least 1",
        ));
    }
    let epochs = l.epochs.unwrap_or(scale.pretrain_epochs);
    at_least_one(&[("lfs_demos.epochs", epochs)])?;
    Ok(Lfs {
        demos: l.demos.clone(),
        epochs,
        epoch_eval_trials: l.epoch_eval_trials,
    })
}

/// `[multitask_complement]` with the target's demos defaulted to a source's.
fn check_complement(c: &MultitaskComplement, scale: &Scale) -> Result<Complement, ExperimentError> {
    if scale.tasks.len() < 2 {
        return Err(invalid(
            "scale.tasks",
            "[multitask_complement] needs at least two tasks (a target and its complement)",
        ));
    }
    let target_demos = c.target_demos.unwrap_or(scale.source_demos);
    at_least_one(&[("multitask_complement.target_demos", target_demos)])?;
    Ok(Complement { target_demos })
}

/// `[affinity_matrix]` into the methods the workers run.
fn check_affinity(a: &AffinityMatrix, scale: &Scale) -> Result<Affinity, ExperimentError> {
    let methods = match &a.methods {
        None => {
            let Some(step_size) = a.step_size else {
                return Err(invalid(
                    "affinity_matrix.step_size",
                    "missing: it sets the scale of every score (or list `methods`)",
                ));
            };
            vec![MethodConfig {
                name: "lookahead".into(),
                kind: MethodKind::Lookahead,
                trajectories: a.trajectories,
                steps: a.steps,
                step_size: Some(step_size),
                optimizer: a.optimizer,
                params: ParamSubset::All,
                loss: LossName::Nll,
                min_std: None,
            }]
        }
        Some(methods) => {
            if methods.is_empty() {
                return Err(invalid(
                    "affinity_matrix.methods",
                    "needs at least one method",
                ));
            }
            methods.clone()
        }
    };
    let mut checked = Vec::new();
    for (i, m) in methods.iter().enumerate() {
        if !is_key_chunk(&m.name) || methods[..i].iter().any(|o| o.name == m.name) {
            return Err(invalid(
                "affinity_matrix.methods.name",
                format!(
                    "{:?} must be a unique name of letters, digits, `_` or `-`",
                    m.name
                ),
            ));
        }
        if m.trajectories > scale.source_demos {
            return Err(invalid(
                "affinity_matrix.trajectories",
                format!(
                    "{} is more than scale.source_demos = {}",
                    m.trajectories, scale.source_demos
                ),
            ));
        }
        let data = if m.trajectories == 0 {
            LookaheadData::Full
        } else {
            LookaheadData::Sampled {
                trajectories: m.trajectories,
            }
        };
        let step = |kind: &str| match m.step_size {
            Some(s) => check_rate("affinity_matrix.step_size", s).map(|()| s),
            None => Err(invalid(
                "affinity_matrix.step_size",
                format!("method {:?} ({kind}) needs a step_size", m.name),
            )),
        };
        let kind = match m.kind {
            MethodKind::Lookahead => {
                at_least_one(&[("affinity_matrix.steps", m.steps)])?;
                AffinityKind::Lookahead {
                    data,
                    steps: m.steps,
                    step_size: step("lookahead")?,
                    optimizer: m.optimizer,
                }
            }
            MethodKind::Tag => AffinityKind::Tag {
                data,
                step_size: step("tag")?,
            },
            MethodKind::Cosine => AffinityKind::Cosine { data },
        };
        let loss = match (m.loss, m.min_std) {
            (LossName::Nll, None) => AffinityLoss::Nll,
            (LossName::ModeMse, None) => AffinityLoss::ModeMse,
            (LossName::FlooredNll, Some(min_std)) => {
                check_rate("affinity_matrix.min_std", min_std)?;
                AffinityLoss::FlooredNll { min_std }
            }
            (LossName::FlooredNll, None) => {
                return Err(invalid(
                    "affinity_matrix.min_std",
                    "floored_nll needs min_std",
                ));
            }
            (_, Some(_)) => {
                return Err(invalid(
                    "affinity_matrix.min_std",
                    "only the floored_nll loss takes min_std",
                ));
            }
        };
        checked.push(AffinityMethod {
            name: m.name.clone(),
            kind,
            params: m.params,
            loss,
        });
    }
    let mut checkpoints = a.checkpoints.clone();
    if checkpoints.is_empty()
        || checkpoints.iter().any(|f| !(*f > 0.0 && *f <= 1.0))
        || (1..checkpoints.len()).any(|i| checkpoints[i] <= checkpoints[i - 1])
    {
        return Err(invalid(
            "affinity_matrix.checkpoints",
            "needs ascending fractions of pre-training in (0, 1]",
        ));
    }
    checkpoints.dedup();
    Ok(Affinity {
        methods: checked,
        checkpoints,
        few_shot_target: a.few_shot_target,
    })
}

/// `[ata]` checked against the affinity's methods and the task count.
fn check_ata(ata: &AtaConfig, affinity: &Affinity, scale: &Scale) -> Result<Ata, ExperimentError> {
    let method = match &ata.method {
        Some(name) => {
            if !affinity.methods.iter().any(|m| &m.name == name) {
                let known: Vec<&str> = affinity.methods.iter().map(|m| m.name.as_str()).collect();
                return Err(invalid(
                    "ata.method",
                    format!("no affinity method {name:?}; methods: {}", known.join(", ")),
                ));
            }
            name.clone()
        }
        None => affinity.methods[0].name.clone(),
    };
    let n = scale.tasks.len() as u32;
    if n < 2 {
        return Err(invalid("scale.tasks", "[ata] needs at least two tasks"));
    }
    let sources = |field: &'static str, k: u32| {
        if (1..n).contains(&k) {
            Ok(())
        } else {
            Err(invalid(
                field,
                format!("{k} sources: a target has 1 to {} other tasks", n - 1),
            ))
        }
    };
    sources("ata.k", ata.k)?;
    sources("ata.random", ata.random)?;
    for &k in &ata.top {
        sources("ata.top", k)?;
    }
    if ata.multi_equal_epochs && scale.pretrain_steps.is_none() {
        return Err(invalid(
            "ata.multi_equal_epochs",
            "needs scale.pretrain_steps: without a step budget Multi already trains for pretrain_epochs",
        ));
    }
    Ok(Ata {
        k: ata.k,
        top: ata.top.clone(),
        random: ata.random,
        score: ata.score,
        method,
        multi_equal_epochs: ata.multi_equal_epochs,
    })
}

/// Every `(field, value)` must be at least 1.
fn at_least_one(fields: &[(&'static str, u32)]) -> Result<(), ExperimentError> {
    match fields.iter().find(|(_, value)| *value == 0) {
        Some((field, _)) => Err(invalid(field, "must be at least 1")),
        None => Ok(()),
    }
}

fn check_rate(field: &'static str, value: f64) -> Result<(), ExperimentError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("{value} is not a positive rate")))
    }
}

/// Task names are checked as they are read ([`TaskId`]); here, that a list
/// has some and none twice.
fn check_tasks(field: &'static str, tasks: &[TaskId]) -> Result<(), ExperimentError> {
    if tasks.is_empty() {
        return Err(invalid(field, "needs at least one task"));
    }
    if let Some(i) = (1..tasks.len()).find(|&i| tasks[..i].contains(&tasks[i])) {
        return Err(invalid(
            field,
            format!("{:?} is listed twice", tasks[i].as_str()),
        ));
    }
    Ok(())
}

/// LIBERO's initial states per task: evaluation trial k starts from state k.
pub const LIBERO_STATES: u32 = 50;

/// What the LIBERO suite cannot do yet, or has no meaning for.
fn check_libero(s: &Scale) -> Result<(), ExperimentError> {
    for (field, trials) in [
        ("scale.eval_trials", s.eval_trials),
        ("scale.epoch_eval_trials", s.epoch_eval_trials),
    ] {
        if trials > LIBERO_STATES {
            return Err(invalid(
                field,
                format!(
                    "{trials} trials on libero_object, which has {LIBERO_STATES} initial states per task (trial k starts from state k)"
                ),
            ));
        }
    }
    if s.record_rollouts > 0 {
        return Err(invalid(
            "scale.record_rollouts",
            "libero_object's rollouts are not recorded for Foxglove yet: set record_rollouts = 0 (the default is 2)",
        ));
    }
    if s.grasp != GraspRule::default() || s.switches != Switches::default() || s.perturb != 0.0 {
        return Err(invalid(
            "scale.grasp",
            "grasp, switches and perturb set the look-alike's expert; libero_object's has none of them",
        ));
    }
    Ok(())
}

fn check_scale(s: &Scale) -> Result<(), ExperimentError> {
    check_tasks("scale.tasks", &s.tasks)?;
    at_least_one(&[
        ("scale.source_demos", s.source_demos),
        ("scale.target_demos", s.target_demos),
        ("scale.pretrain_epochs", s.pretrain_epochs),
        ("scale.finetune_epochs", s.finetune_epochs),
        ("scale.eval_trials", s.eval_trials),
        ("scale.batch_size", s.batch_size),
        ("scale.chunk", s.chunk),
    ])?;
    if s.record_rollouts > s.eval_trials {
        return Err(invalid(
            "scale.record_rollouts",
            format!(
                "{} is more than eval_trials = {}",
                s.record_rollouts, s.eval_trials
            ),
        ));
    }
    if s.pretrain_steps == Some(0) {
        return Err(invalid("scale.pretrain_steps", "must be at least 1"));
    }
    if let Some(decay) = s.ema
        && !(decay > 0.0 && decay < 1.0)
    {
        return Err(invalid("scale.ema", format!("{decay} is not in (0, 1)")));
    }
    if let Some(min_std) = s.min_std
        && !(min_std > 0.0 && min_std < 1.0)
    {
        return Err(invalid(
            "scale.min_std",
            format!("{min_std} is not in (0, 1)"),
        ));
    }
    if !(0.0..=1.0).contains(&s.perturb) {
        return Err(invalid(
            "scale.perturb",
            format!("{} is not in [0, 1]", s.perturb),
        ));
    }
    if s.suite == SuiteName::LiberoObject {
        check_libero(s)?;
    }
    check_rate("scale.lr", s.lr)?;
    check_rate("scale.finetune_lr", s.finetune_lr)?;
    if let Some(min) = s.finetune_lr_min {
        check_rate("scale.finetune_lr_min", min)?;
        if min > s.finetune_lr {
            return Err(invalid(
                "scale.finetune_lr_min",
                format!("{min} is above finetune_lr = {}", s.finetune_lr),
            ));
        }
    }
    Ok(())
}
