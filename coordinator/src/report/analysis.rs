//! What the report computes about matrices, apart from how it renders
//! them: test-retest reliability between replicates, self-affinity ranks,
//! top-1 picks, and whether transfer follows the target's spot or its
//! shape family. Pure functions of `matrix[source][target]`.

use ata_common::ids::TaskId;
use ata_common::stats::{double_centre, mean_t95, off_diagonal, spearman, spearman_brown};

use crate::plan::rank_desc;

/// `matrix[source][target]`, `None` where not measured.
pub type Matrix = Vec<Vec<Option<f64>>>;

/// Test-retest reliability of a matrix measured once per replicate.
#[derive(Debug, Clone, PartialEq)]
pub struct Retest {
    /// Replicate pairs with a complete matrix on both sides.
    pub pairs: usize,
    /// Mean over pairs of Spearman's rho between the two replicates'
    /// double-centred off-diagonal entries: the reliability of one
    /// replicate.
    pub rho: Option<f64>,
    /// Its Spearman-Brown projection to the mean of every replicate; none
    /// where `rho` is not positive.
    pub projected: Option<f64>,
    /// Replicates with a complete matrix: the `k` of the projection (a
    /// run whose last seed is unfinished projects to fewer than it has).
    pub replicates: usize,
    /// Share of (pair, target) where both replicates' top source agrees.
    pub top1: Option<f64>,
}

/// [`Retest`] of `matrices`, one per replicate.
pub fn retest(matrices: &[Matrix]) -> Retest {
    let centred: Vec<Option<Vec<f64>>> = matrices
        .iter()
        .map(|m| double_centre(m).and_then(|d| off_diagonal(&d)))
        .collect();
    let (mut rhos, mut agree, mut compared, mut complete) = (Vec::new(), 0usize, 0usize, 0usize);
    for a in 0..matrices.len() {
        for b in a + 1..matrices.len() {
            let (Some(x), Some(y)) = (&centred[a], &centred[b]) else {
                continue;
            };
            complete += 1;
            if let Some(r) = spearman(x, y) {
                rhos.push(r);
            }
            for (ta, tb) in top1(&matrices[a]).iter().zip(top1(&matrices[b])) {
                if let (Some(ta), Some(tb)) = (ta, tb) {
                    compared += 1;
                    agree += usize::from(*ta == tb);
                }
            }
        }
    }
    let rho = (!rhos.is_empty()).then(|| rhos.iter().sum::<f64>() / rhos.len() as f64);
    let replicates = centred.iter().filter(|c| c.is_some()).count();
    Retest {
        pairs: complete,
        rho,
        // Spearman-Brown projects a positive reliability; at or below zero
        // there is nothing to project (rho = -1 would give -inf).
        projected: rho
            .filter(|&r| r > 0.0)
            .map(|r| spearman_brown(r, replicates)),
        replicates,
        top1: (compared > 0).then(|| agree as f64 / compared as f64),
    }
}

/// Each target's highest-scoring other source (ties by task order).
pub fn top1(m: &Matrix) -> Vec<Option<usize>> {
    let n = m.len();
    (0..n)
        .map(|j| {
            let column: Option<Vec<(usize, f64)>> = (0..n)
                .filter(|&i| i != j)
                .map(|i| m[i][j].map(|v| (i, v)))
                .collect();
            rank_desc(&column?).first().copied()
        })
        .collect()
}

/// The rank (1 = highest) of each task's score with itself among every
/// source of its column, ties by task order.
pub fn self_ranks(m: &Matrix) -> Vec<Option<usize>> {
    let n = m.len();
    (0..n)
        .map(|j| {
            let column: Option<Vec<(usize, f64)>> =
                (0..n).map(|i| m[i][j].map(|v| (i, v))).collect();
            rank_desc(&column?)
                .iter()
                .position(|&i| i == j)
                .map(|r| r + 1)
        })
        .collect()
}

/// The mean of `m` over cells of the off-diagonal that `pick` takes.
fn mean_where(m: &Matrix, pick: impl Fn(usize, usize) -> bool) -> Option<f64> {
    let values: Vec<f64> = (0..m.len())
        .flat_map(|i| (0..m.len()).map(move |j| (i, j)))
        .filter(|&(i, j)| i != j && pick(i, j))
        .filter_map(|(i, j)| m[i][j])
        .collect();
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Off-diagonal means of `m` by whether source and target share the spot
/// and the shape family.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layout {
    pub same_spot: Option<f64>,
    pub other_spot: Option<f64>,
    pub same_family: Option<f64>,
    pub other_family: Option<f64>,
}

impl Layout {
    pub fn of(m: &Matrix, tasks: &[TaskId]) -> Self {
        let layout: Vec<_> = tasks.iter().map(|t| t.layout()).collect();
        let spot = |i: usize, j: usize| layout[i].1 == layout[j].1;
        let family = |i: usize, j: usize| layout[i].0 == layout[j].0;
        Self {
            same_spot: mean_where(m, spot),
            other_spot: mean_where(m, |i, j| !spot(i, j)),
            same_family: mean_where(m, family),
            other_family: mean_where(m, |i, j| !family(i, j)),
        }
    }

    /// Same spot minus other spot.
    pub fn spot_effect(&self) -> Option<f64> {
        Some(self.same_spot? - self.other_spot?)
    }

    /// Same family minus other family.
    pub fn family_effect(&self) -> Option<f64> {
        Some(self.same_family? - self.other_family?)
    }
}

/// A one-bit layout rule as a predictor matrix: 1 where `same` holds for
/// the source's and the target's layouts, 0 elsewhere, the diagonal left
/// out. `same_spot` and `same_family` are the rules the report tests every
/// affinity against.
pub fn layout_rule(tasks: &[TaskId], same: impl Fn(Place, Place) -> bool) -> Matrix {
    let layout: Vec<Place> = tasks.iter().map(|t| t.layout()).collect();
    (0..layout.len())
        .map(|i| {
            (0..layout.len())
                .map(|j| (i != j).then(|| f64::from(u8::from(same(layout[i], layout[j])))))
                .collect()
        })
        .collect()
}

/// A task's layout: its shape family and its spot.
pub type Place = (ata_common::ids::Family, ata_common::ids::Spot);

/// The source shares the target's spot.
pub fn same_spot(a: Place, b: Place) -> bool {
    a.1 == b.1
}

/// The source is of the target's shape family.
pub fn same_family(a: Place, b: Place) -> bool {
    a.0 == b.0
}

/// Whether the task set lets spot and family be told apart: both factors
/// vary among the off-diagonal pairs and neither decides the other.
pub fn layout_is_crossed(tasks: &[TaskId]) -> bool {
    let layout: Vec<_> = tasks.iter().map(|t| t.layout()).collect();
    let mut kinds = [false; 4];
    for (i, a) in layout.iter().enumerate() {
        for (j, b) in layout.iter().enumerate() {
            if i != j {
                kinds[usize::from(a.0 == b.0) * 2 + usize::from(a.1 == b.1)] = true;
            }
        }
    }
    kinds[1] && kinds[2]
}

/// What a success rate can be.
pub const RATE: (f64, f64) = (0.0, 1.0);
/// What a difference of two success rates can be.
pub const DIFFERENCE: (f64, f64) = (-1.0, 1.0);

/// A per-replicate quantity as mean and t interval over replicates, or the
/// one value when there is one. The interval is cut to `range`, what the
/// quantity can be ([`RATE`], [`DIFFERENCE`]): with few seeds a t interval
/// can reach past it (a rate's below 0), which no value can.
pub fn over_seeds(values: &[f64], range: (f64, f64)) -> String {
    match (values, mean_t95(values)) {
        ([], _) => "-".into(),
        ([v], _) => format!("{v:.3} (one seed)"),
        (_, Some(m)) => format!(
            "{:.3} [{:.3}, {:.3}]",
            m.mean,
            m.lo.clamp(range.0, range.1),
            m.hi.clamp(range.0, range.1)
        ),
        (_, None) => "-".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two seeds far apart: the t interval (12.706 x 0.45 about 0.5) is cut
    /// where the quantity ends, and is untouched inside it.
    #[test]
    fn intervals_are_cut_to_what_the_quantity_can_be() {
        assert_eq!(over_seeds(&[0.05, 0.95], RATE), "0.500 [0.000, 1.000]");
        assert_eq!(
            over_seeds(&[0.05, 0.95], (-10.0, 10.0)),
            "0.500 [-5.218, 6.218]"
        );
        assert_eq!(over_seeds(&[0.5, 0.6, 0.55], RATE), "0.550 [0.426, 0.674]");
        assert_eq!(
            over_seeds(&[-0.9, 0.1], DIFFERENCE),
            "-0.400 [-1.000, 1.000]"
        );
        assert_eq!(over_seeds(&[0.3], RATE), "0.300 (one seed)");
    }

    fn full(f: impl Fn(usize, usize) -> f64, n: usize) -> Matrix {
        (0..n)
            .map(|i| (0..n).map(|j| Some(f(i, j))).collect())
            .collect()
    }

    #[test]
    fn retest_of_identical_and_of_reversed_replicates() {
        let a = full(|i, j| ((i * 5 + j * 3) % 7) as f64 + 10.0 * j as f64, 4);
        let same = retest(&[a.clone(), a.clone()]);
        assert_eq!(same.pairs, 1);
        assert!((same.rho.unwrap() - 1.0).abs() < 1e-12);
        assert!((same.projected.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(same.top1, Some(1.0));
        let negated: Matrix = a
            .iter()
            .map(|r| r.iter().map(|v| v.map(|v| -v)).collect())
            .collect();
        let opposite = retest(&[a.clone(), negated]);
        assert!((opposite.rho.unwrap() + 1.0).abs() < 1e-12);
        // Spearman-Brown of -1 at two seeds is -2 / 0: nothing projected.
        assert_eq!(opposite.projected, None);
        // Three replicates: three pairs; one incomplete leaves one pair.
        assert_eq!(retest(&[a.clone(), a.clone(), a.clone()]).pairs, 3);
        let mut hole = a.clone();
        hole[0][1] = None;
        assert_eq!(retest(&[a.clone(), a, hole]).pairs, 1);
    }

    #[test]
    fn self_ranks_and_top_picks() {
        // Column 0: task 0 highest on itself; column 1: task 1 second.
        let m = vec![
            vec![Some(0.9), Some(0.5), Some(0.1)],
            vec![Some(0.2), Some(0.4), Some(0.3)],
            vec![Some(0.3), Some(0.1), Some(0.8)],
        ];
        assert_eq!(self_ranks(&m), vec![Some(1), Some(2), Some(1)]);
        assert_eq!(top1(&m), vec![Some(2), Some(0), Some(1)]);
    }

    #[test]
    fn layout_effects_on_a_crossed_design() {
        let tasks: Vec<TaskId> = ["alphabet_soup", "milk", "tomato_sauce", "orange_juice"]
            .map(|t| TaskId::parse(t).unwrap())
            .to_vec();
        assert!(layout_is_crossed(&tasks));
        // Cans soup (A) and tomato (B), cartons milk (A) and juice (B):
        // transfer 1 between same-spot pairs, 0 otherwise.
        let spots = [0, 0, 1, 1];
        let m = full(|i, j| f64::from(u8::from(spots[i] == spots[j])), 4);
        let l = Layout::of(&m, &tasks);
        assert_eq!(l.spot_effect(), Some(1.0));
        assert_eq!(l.family_effect(), Some(-0.5));
        let uncrossed: Vec<TaskId> = ["alphabet_soup", "milk"]
            .map(|t| TaskId::parse(t).unwrap())
            .to_vec();
        assert!(!layout_is_crossed(&uncrossed));
    }
}
