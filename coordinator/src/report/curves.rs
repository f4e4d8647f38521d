//! Training curves: one figure per kind of training job.

use std::collections::BTreeMap;
use std::fmt::Write;

use ata_common::protocol::JobOutput;

use super::{RunRecord, svg};

/// Training curves, one figure per kind of training job: every job's mean
/// loss per epoch, and their mean.
pub(super) fn curve_section(run: &RunRecord, md: &mut String, figures: &mut Vec<(String, String)>) {
    let mut by_kind: BTreeMap<String, Vec<&[ata_common::protocol::jobs::CurvePoint]>> =
        BTreeMap::new();
    for (job, output) in &run.outputs {
        if let JobOutput::Train { curve, .. } = output
            && !curve.is_empty()
        {
            let [_, kind, _, _] = crate::export::id_parts(job.as_str());
            by_kind.entry(kind).or_default().push(curve);
        }
    }
    if by_kind.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Training curves\n\nEach training job's mean loss per epoch (the mixture's negative log-likelihood; epoch 0 is a fine-tune's loss before its first step), a grey line per job and their mean in blue, by kind of job.\n"
    );
    for (kind, curves) in &by_kind {
        let mut series: Vec<svg::Series> = curves
            .iter()
            .map(|c| svg::Series {
                points: c.iter().map(|p| (f64::from(p.epoch), p.loss)).collect(),
                color: "#c4c4c4",
                width: 1.0,
                label: None,
            })
            .collect();
        let mut per_epoch: BTreeMap<u32, (f64, usize)> = BTreeMap::new();
        for p in curves.iter().flat_map(|c| c.iter()) {
            let e = per_epoch.entry(p.epoch).or_default();
            e.0 += p.loss;
            e.1 += 1;
        }
        series.push(svg::Series {
            points: per_epoch
                .iter()
                .map(|(&epoch, &(sum, n))| (f64::from(epoch), sum / n as f64))
                .collect(),
            color: "#21529f",
            width: 2.5,
            label: Some(format!("mean of {} jobs", curves.len())),
        });
        let name = format!("curves_{kind}.svg");
        let _ = writeln!(md, "![training curves of `{kind}` jobs]({name})\n");
        figures.push((
            name,
            svg::lines(
                &format!("training loss: {kind}"),
                "epoch",
                "mean loss",
                &series,
            ),
        ));
    }
}
