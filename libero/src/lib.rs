//! LIBERO itself, read from the files `scripts/libero.sh` fetches into
//! `.deps/libero-0.1.1`: its BDDL task files ([`bddl`]), its 50 initial states
//! per task ([`init_states`]), where each object's MJCF lives ([`assets`]),
//! and the MJCF of a task's whole scene ([`scene`]), in which those states
//! load as they are; robosuite's OSC_POSE controller and Panda gripper
//! ([`osc`]) and LIBERO's goal predicates ([`predicates`]) as pure
//! computations on what MuJoCo gives (docs/libero.md has the provenance and
//! the facts they need).
//!
//! ```no_run
//! use ata_libero::{LiberoRoot, Suite, StateLayout, bddl, init_states};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let root = LiberoRoot::in_clone();
//! root.check()?;
//! let task = "pick_up_the_alphabet_soup_and_place_it_in_the_basket";
//! let problem = bddl::parse_file(&root.bddl_file(Suite::LiberoObject, task))?;
//! let states = init_states::load(&root.init_file(Suite::LiberoObject, task))?;
//! let layout = StateLayout::free_objects(problem.objects.len());
//! assert_eq!(states.cols(), layout.cols());
//! let soup_pose = &states.row(0)[layout.object_qpos(0)]; // x y z qw qx qy qz
//! # let _ = soup_pose; Ok(()) }
//! ```
//!
//! # LIBERO-Object's initial-state layout
//!
//! Each row of a LIBERO-Object `.pruned_init` file is robosuite's flattened
//! `MjSimState`, `[time, qpos (nq), qvel (nv)]`, 110 numbers:
//!
//! - `time` (index 0), 0 in every row;
//! - `qpos`, 58 = 7 Panda arm joints + 2 finger joints (`robot0_`, `gripper0_`),
//!   then 7 per object (free joint: x y z, then the quaternion w x y z), the
//!   objects in the order the BDDL `:objects` section lists them;
//! - `qvel`, 51 = 7 + 2 + 6 per object, all 0 in every row.
//!
//! The order follows LIBERO's model: robosuite's `ManipulationTask` adds the
//! robot, then `objects_dict` (filled from the BDDL in file order), then the
//! fixtures, which in LIBERO-Object have no joints. Other suites add the
//! joints of articulated fixtures (drawers, doors, knobs), so
//! [`StateLayout::free_objects`] holds for LIBERO-Object only; the tests check
//! it against every LIBERO-Object file.

pub mod assets;
pub mod bddl;
pub mod env;
pub mod expert;
pub mod init_states;
pub mod osc;
pub mod predicates;
pub mod scene;
pub mod sim;

use std::ops::Range;
use std::path::{Path, PathBuf};

/// LIBERO's five task suites, each a folder of BDDL and initial-state files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Suite {
    LiberoObject,
    LiberoSpatial,
    LiberoGoal,
    Libero10,
    Libero90,
}

impl Suite {
    pub const ALL: [Suite; 5] = [
        Self::LiberoObject,
        Self::LiberoSpatial,
        Self::LiberoGoal,
        Self::Libero10,
        Self::Libero90,
    ];

    /// Actions an evaluation episode may take: the limits OpenVLA's LIBERO
    /// evaluation (`experiments/robot/libero/run_libero_eval.py`) uses and
    /// later LIBERO papers copy, each a little above the suite's longest
    /// human demonstration (254 actions in LIBERO-Object). LIBERO's own
    /// evaluation config leaves it to the caller.
    pub fn horizon(self) -> u32 {
        match self {
            Self::LiberoSpatial => 220,
            Self::LiberoObject => 280,
            Self::LiberoGoal => 300,
            Self::Libero10 => 520,
            Self::Libero90 => 400,
        }
    }

    /// The folder name LIBERO uses, e.g. `libero_object`.
    pub fn dir(self) -> &'static str {
        match self {
            Self::LiberoObject => "libero_object",
            Self::LiberoSpatial => "libero_spatial",
            Self::LiberoGoal => "libero_goal",
            Self::Libero10 => "libero_10",
            Self::Libero90 => "libero_90",
        }
    }
}

/// The extracted LIBERO tree, by default the clone's `.deps/libero-0.1.1`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiberoRoot(PathBuf);

/// The tree is absent or incomplete, or a suite folder cannot be listed.
#[derive(Debug, thiserror::Error)]
pub enum LiberoError {
    #[error(
        "{path} is not a complete LIBERO tree: run scripts/libero.sh (or point ATA_LIBERO_DIR at one)"
    )]
    Missing { path: String },
    #[error("listing {path}")]
    List {
        path: String,
        source: std::io::Error,
    },
}

impl LiberoRoot {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self(path.into())
    }

    /// The environment variable that names the tree on a machine without
    /// this clone (a worker deployed elsewhere).
    pub const ENV: &'static str = "ATA_LIBERO_DIR";

    /// `$ATA_LIBERO_DIR` when set, else the clone's (what the worker uses).
    pub fn located() -> Self {
        match std::env::var_os(Self::ENV) {
            Some(dir) if !dir.is_empty() => Self(PathBuf::from(dir)),
            _ => Self::in_clone(),
        }
    }

    /// Where `scripts/libero.sh` extracts to in this clone.
    pub fn in_clone() -> Self {
        Self(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.deps/libero-0.1.1"))
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Fails unless the fetch script finished (it writes `.complete` last).
    pub fn check(&self) -> Result<(), LiberoError> {
        if self.0.join(".complete").is_file() {
            Ok(())
        } else {
            Err(LiberoError::Missing {
                path: self.0.display().to_string(),
            })
        }
    }

    pub fn bddl_file(&self, suite: Suite, task: &str) -> PathBuf {
        self.0
            .join("bddl_files")
            .join(suite.dir())
            .join(format!("{task}.bddl"))
    }

    pub fn init_file(&self, suite: Suite, task: &str) -> PathBuf {
        self.0
            .join("init_files")
            .join(suite.dir())
            .join(format!("{task}.pruned_init"))
    }

    /// LIBERO's `assets/` tree (scenes, objects, textures).
    pub fn assets(&self) -> PathBuf {
        self.0.join("assets")
    }

    /// robosuite 1.4.0's `models/assets` (robots, grippers, mounts, base.xml).
    pub fn robosuite_assets(&self) -> PathBuf {
        self.0.join("robosuite/models/assets")
    }

    /// A suite's task names (BDDL file stems), sorted. LIBERO's own order is
    /// `benchmark/libero_suite_task_map.py` (docs/libero.md).
    pub fn tasks(&self, suite: Suite) -> Result<Vec<String>, LiberoError> {
        let dir = self.0.join("bddl_files").join(suite.dir());
        let list_error = |source| LiberoError::List {
            path: dir.display().to_string(),
            source,
        };
        let mut tasks = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(list_error)? {
            let name = entry
                .map_err(list_error)?
                .file_name()
                .to_string_lossy()
                .into_owned();
            if let Some(stem) = name.strip_suffix(".bddl") {
                tasks.push(stem.to_string());
            }
        }
        tasks.sort();
        Ok(tasks)
    }
}

/// Where each part of a flattened state row lies, for a scene of the Panda
/// (7 arm + 2 finger joints) and `objects` free-jointed objects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StateLayout {
    pub nq: usize,
    pub nv: usize,
}

impl StateLayout {
    /// The Panda's arm and finger joints.
    pub const ROBOT_DOFS: usize = 9;

    pub fn free_objects(objects: usize) -> Self {
        Self {
            nq: Self::ROBOT_DOFS + 7 * objects,
            nv: Self::ROBOT_DOFS + 6 * objects,
        }
    }

    /// Time, qpos, qvel.
    pub fn cols(self) -> usize {
        1 + self.nq + self.nv
    }

    pub fn qpos(self) -> Range<usize> {
        1..1 + self.nq
    }

    pub fn qvel(self) -> Range<usize> {
        1 + self.nq..self.cols()
    }

    /// The 7 arm joint angles.
    pub fn arm_qpos(self) -> Range<usize> {
        1..8
    }

    /// The two finger slides.
    pub fn finger_qpos(self) -> Range<usize> {
        8..10
    }

    /// Object `k`'s free joint: x y z qw qx qy qz.
    pub fn object_qpos(self, k: usize) -> Range<usize> {
        let start = 1 + Self::ROBOT_DOFS + 7 * k;
        start..start + 7
    }
}
