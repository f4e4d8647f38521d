//! The paper's numbers (LIBERO-Object, 10 tasks, 20 rollouts each; see
//! DESIGN.md), each typed once: the reports print them beside the run's.

/// Table 2: LFS by the target's demos.
const LFS: [(u32, f64); 4] = [(5, 0.01), (10, 0.15), (25, 0.66), (50, 0.81)];
/// The multitask complement then fine-tuned on the target's 50 demos.
pub const COMPLEMENT_50: f64 = 0.70;
/// Table 3 (10 target demos): LFS, Multi, Random 3, ATA.
pub const FEW_SHOT_LFS: f64 = 0.145;
pub const MULTI: f64 = 0.625;
/// Tables 3 and 4: three random sources.
const RANDOM_3: f64 = 0.455;
/// Table 3's ATA: its top source.
pub const ATA: f64 = 0.775;
/// Table 4: ATA's top k.
const TOP: [(u32, f64); 3] = [(1, ATA), (3, 0.740), (5, 0.605)];

fn lookup(table: &[(u32, f64)], n: u32) -> Option<f64> {
    table.iter().find(|(k, _)| *k == n).map(|(_, v)| *v)
}

pub fn lfs(demos: u32) -> Option<f64> {
    lookup(&LFS, demos)
}

pub fn top(k: u32) -> Option<f64> {
    lookup(&TOP, k)
}

/// Random with `n` sources (the paper drew three).
pub fn random(n: u32) -> Option<f64> {
    (n == 3).then_some(RANDOM_3)
}
