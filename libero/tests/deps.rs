//! Checks against the real LIBERO files in `.deps/libero-0.1.1`: every BDDL
//! file parses, every LIBERO-Object initial state loads as numpy reads it and
//! has the documented layout, every object category resolves to a file.
//! They fail, by design, until `scripts/libero.sh` has run.

use anyhow::Context;
use ata_libero::bddl::{self, PredicateKind, Problem};
use ata_libero::{LiberoRoot, StateLayout, Suite, assets, init_states};

fn root() -> anyhow::Result<LiberoRoot> {
    let root = LiberoRoot::in_clone();
    root.check()
        .context("while looking for LIBERO's files (run scripts/libero.sh)")?;
    Ok(root)
}

fn problem(root: &LiberoRoot, suite: Suite, task: &str) -> anyhow::Result<Problem> {
    let path = root.bddl_file(suite, task);
    bddl::parse_file(&path).with_context(|| format!("while parsing {}", path.display()))
}

/// (task, sum of all values, sum of row 0, row 0 [1..4], row 49 [10..13]), from numpy
/// (libero-research's py/expected.py, pickle.loads of data.pkl).
type Expected = (&'static str, f64, f64, [f64; 3], [f64; 3]);
const EXPECTED: &[Expected] = &[
    (
        "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
        517.4709980843543,
        10.370165761808998,
        [
            -0.017235390026984466,
            -0.1316815596726291,
            -0.00551779483578863,
        ],
        [-0.12, -0.24000000000000002, 0.015],
    ),
    (
        "pick_up_the_bbq_sauce_and_place_it_in_the_basket",
        519.2678915000976,
        10.367988307081166,
        [
            0.026360642791628645,
            -0.158250444978374,
            -0.021942675470671517,
        ],
        [
            0.05014338698274839,
            -0.10765711140375048,
            0.034999999999999996,
        ],
    ),
    (
        "pick_up_the_butter_and_place_it_in_the_basket",
        521.6301637078379,
        10.435010287430334,
        [
            -0.003937330622114344,
            -0.15230670949711164,
            0.0036016351561111142,
        ],
        [
            -0.11662324084103434,
            -0.24414335443653687,
            -0.005000000000000001,
        ],
    ),
    (
        "pick_up_the_chocolate_pudding_and_place_it_in_the_basket",
        571.9806196220005,
        11.37994804707307,
        [
            -0.009168347711471026,
            -0.16795565857680614,
            -0.02299749323207472,
        ],
        [-0.12, -0.24, 0.034999999999999996],
    ),
    (
        "pick_up_the_cream_cheese_and_place_it_in_the_basket",
        517.4992501205807,
        10.39653475606704,
        [
            0.017271546196263334,
            -0.16444085404384554,
            -0.013477986552819834,
        ],
        [0.053947844162708064, -0.09764973508525436, 0.0],
    ),
    (
        "pick_up_the_ketchup_and_place_it_in_the_basket",
        569.6664532131315,
        11.413503021474513,
        [
            0.031711254801589206,
            -0.17059205590063953,
            -0.008840180703973483,
        ],
        [-0.12, -0.24000000000000002, 0.034999999999999996],
    ),
    (
        "pick_up_the_milk_and_place_it_in_the_basket",
        497.79329849347033,
        9.924038583914497,
        [
            -0.02229254394805463,
            -0.15654639193218106,
            -0.010308943180326718,
        ],
        [
            -0.12444088081717534,
            -0.24479165505034103,
            0.034999999999999996,
        ],
    ),
    (
        "pick_up_the_orange_juice_and_place_it_in_the_basket",
        550.5237964383016,
        10.906710529392505,
        [
            -0.01911786759855453,
            -0.16807834434278088,
            -0.023073785196275457,
        ],
        [0.05000000000000001, -0.1, 0.034999999999999996],
    ),
    (
        "pick_up_the_salad_dressing_and_place_it_in_the_basket",
        569.8116477185822,
        11.37982817723865,
        [
            0.004164242406289014,
            -0.15399921747219725,
            0.006096839511745171,
        ],
        [0.05000000000000001, -0.1, 0.034999999999999996],
    ),
    (
        "pick_up_the_tomato_sauce_and_place_it_in_the_basket",
        520.5525437024108,
        10.410077420333781,
        [
            -0.0015814922727650283,
            -0.17640097979222777,
            -0.00863943649564112,
        ],
        [0.05000000000000001, -0.1, 0.034999999999999996],
    ),
];

#[test]
fn every_bddl_file_of_the_five_suites_parses() -> anyhow::Result<()> {
    let root = root()?;
    let mut counts = Vec::new();
    for suite in Suite::ALL {
        let tasks = root.tasks(suite)?;
        for task in &tasks {
            let p = problem(&root, suite, task)?;
            assert_eq!(p.domain, "robosuite", "{task}");
            assert!(!p.objects.is_empty() && !p.language.is_empty(), "{task}");
            assert!(!p.goal.atoms().is_empty(), "{task} has no goal predicate");
            for pred in p.init.iter().chain(p.goal.atoms()) {
                let arity = match pred.kind {
                    PredicateKind::On | PredicateKind::In => 2,
                    _ => 1,
                };
                assert_eq!(pred.args.len(), arity, "{task} line {}", pred.line);
            }
        }
        counts.push((suite.dir(), tasks.len()));
    }
    assert_eq!(
        counts,
        [
            ("libero_object", 10),
            ("libero_spatial", 10),
            ("libero_goal", 10),
            ("libero_10", 10),
            ("libero_90", 90)
        ]
    );
    Ok(())
}

#[test]
fn libero_object_problems_are_floor_scenes_with_a_basket_goal() -> anyhow::Result<()> {
    let root = root()?;
    for task in root.tasks(Suite::LiberoObject)? {
        let p = problem(&root, Suite::LiberoObject, &task)?;
        assert_eq!(p.name, "libero_floor_manipulation");
        assert_eq!(p.objects.len(), 7, "{task}");
        let goal = p.goal.atoms();
        assert_eq!(goal.len(), 1);
        assert_eq!(goal[0].kind, PredicateKind::In);
        assert_eq!(goal[0].args[1].0, "basket_1_contain_region");
        assert_eq!(goal[0].args[0], p.obj_of_interest[0]);
        // Every object starts On a floor region the file defines.
        for d in &p.objects {
            let on = p
                .init
                .iter()
                .find(|i| i.kind == PredicateKind::On && i.args[0] == d.name);
            let region = on.map(|i| i.args[1].0.clone()).unwrap_or_default();
            assert!(
                p.regions
                    .iter()
                    .any(|r| r.key() == region && r.ranges.len() == 1),
                "{task}: {}",
                d.name
            );
        }
    }
    Ok(())
}

#[test]
fn libero_object_initial_states_load_as_numpy_reads_them() -> anyhow::Result<()> {
    let root = root()?;
    assert_eq!(root.tasks(Suite::LiberoObject)?.len(), EXPECTED.len());
    for (task, sum, row0_sum, row0, row49) in EXPECTED {
        let path = root.init_file(Suite::LiberoObject, task);
        let s = init_states::load(&path)
            .with_context(|| format!("while loading {}", path.display()))?;
        assert_eq!((s.rows(), s.cols()), (50, 110), "{task}");
        let total: f64 = s.iter().flatten().sum();
        assert!(
            (total - sum).abs() < 1e-9,
            "{task}: sum {total} vs numpy's {sum}"
        );
        let first: f64 = s.row(0).iter().sum();
        assert!(
            (first - row0_sum).abs() < 1e-12,
            "{task}: row 0 sums to {first} vs {row0_sum}"
        );
        // Single values are bit-identical to numpy's.
        assert_eq!(&s.row(0)[1..4], row0, "{task}");
        assert_eq!(&s.row(49)[10..13], row49, "{task}");
    }
    Ok(())
}

#[test]
fn every_initial_state_file_of_the_five_suites_loads() -> anyhow::Result<()> {
    let root = root()?;
    for suite in Suite::ALL {
        for task in root.tasks(suite)? {
            let path = root.init_file(suite, &task);
            let s = init_states::load(&path)
                .with_context(|| format!("while loading {}", path.display()))?;
            assert_eq!(s.rows(), 50, "{task}");
        }
    }
    Ok(())
}

/// The layout the crate docs state: time, 9 robot + 7 per BDDL object qpos,
/// 9 + 6 per object qvel; unit quaternions, zero time and velocity, each
/// object within its BDDL region. The region is widened by 1 cm: LIBERO's
/// sampler shrinks a range by the object's radius and, for ranges narrower
/// than the object (the basket's 2 cm), numpy's uniform then draws outside it
/// (up to 0.5 cm in these files).
#[test]
fn libero_object_states_have_the_documented_layout() -> anyhow::Result<()> {
    let root = root()?;
    for task in root.tasks(Suite::LiberoObject)? {
        let p = problem(&root, Suite::LiberoObject, &task)?;
        let s = init_states::load(&root.init_file(Suite::LiberoObject, &task))?;
        let layout = StateLayout::free_objects(p.objects.len());
        assert_eq!(
            (layout.nq, layout.nv, layout.cols()),
            (58, 51, s.cols()),
            "{task}"
        );
        for row in s.iter() {
            assert_eq!(row[0], 0.0, "{task}: time");
            assert!(row[layout.qvel()].iter().all(|v| *v == 0.0), "{task}: qvel");
            let fingers = &row[layout.finger_qpos()];
            assert!(
                fingers[0] > 0.0 && fingers[1] < 0.0 && fingers[0] < 0.05,
                "{task}: fingers {fingers:?}"
            );
            for (k, d) in p.objects.iter().enumerate() {
                let pose = &row[layout.object_qpos(k)];
                let norm = pose[3..].iter().map(|q| q * q).sum::<f64>().sqrt();
                assert!(
                    (norm - 1.0).abs() < 1e-9,
                    "{task}: {} quaternion norm {norm}",
                    d.name
                );
                let on = p
                    .init
                    .iter()
                    .find(|i| i.kind == PredicateKind::On && i.args[0] == d.name);
                let region = p
                    .regions
                    .iter()
                    .find(|r| on.is_some_and(|i| i.args[1].0 == r.key()));
                let rect = region
                    .and_then(|r| r.ranges.first())
                    .context("object without a region")?;
                let margin = 0.01;
                assert!(
                    pose[0] >= rect.x_min - margin
                        && pose[0] <= rect.x_max + margin
                        && pose[1] >= rect.y_min - margin
                        && pose[1] <= rect.y_max + margin,
                    "{task}: {} at {:?} outside {rect:?}",
                    d.name,
                    &pose[..2]
                );
            }
        }
    }
    Ok(())
}

#[test]
fn every_category_of_every_suite_resolves_to_an_existing_xml() -> anyhow::Result<()> {
    let root = root()?;
    let mut seen = std::collections::BTreeSet::new();
    for suite in Suite::ALL {
        for task in root.tasks(suite)? {
            let p = problem(&root, suite, &task)?;
            let scene = root.assets().join(assets::scene_xml(&p.name)?);
            assert!(scene.is_file(), "{task}: {}", scene.display());
            for d in p.objects.iter().chain(
                p.fixtures
                    .iter()
                    .filter(|f| !assets::is_arena_fixture(&f.category)),
            ) {
                let xml = root.assets().join(assets::object_xml(&d.category)?);
                assert!(xml.is_file(), "{task}: {} -> {}", d.category, xml.display());
                seen.insert((suite, d.category.0.clone()));
            }
        }
    }
    let object_spatial = seen
        .iter()
        .filter(|(s, _)| matches!(s, Suite::LiberoObject | Suite::LiberoSpatial))
        .count();
    assert_eq!(
        object_spatial,
        11 + 6,
        "categories of LIBERO-Object and LIBERO-Spatial: {seen:?}"
    );
    Ok(())
}

#[test]
fn robosuite_files_are_there() -> anyhow::Result<()> {
    let root = root()?;
    let rs = root.robosuite_assets();
    for f in [
        "robots/panda/robot.xml",
        "grippers/panda_gripper.xml",
        "mounts/rethink_mount.xml",
        "base.xml",
    ] {
        assert!(rs.join(f).is_file(), "{f}");
    }
    let osc = std::fs::read_to_string(
        root.path()
            .join("robosuite/controllers/config/osc_pose.json"),
    )?;
    assert!(osc.contains("\"kp\": 150") && osc.contains("\"type\": \"OSC_POSE\""));
    Ok(())
}
