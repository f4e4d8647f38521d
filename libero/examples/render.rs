//! Renders LIBERO's agentview of one LIBERO-Object task to a PNG: initial
//! state 0, after 0.5 s of physics with the arm held (the objects settle
//! out of the floor first; tests/scene.rs says why).
//!
//! ```sh
//! cargo run --manifest-path libero/Cargo.toml --example render -- \
//!     pick_up_the_alphabet_soup_and_place_it_in_the_basket out.png 128
//! ```

use anyhow::{Context, Result, bail};
use ata_libero::scene::{self, FINGER_INIT_QPOS, OFFSCREEN_SIZE};
use ata_libero::{LiberoRoot, StateLayout, Suite, bddl, init_states};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

/// 10 control steps of 25 physics steps.
const SETTLE_STEPS: usize = 250;

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [task, out, size] = args.as_slice() else {
        bail!("usage: render TASK OUT.png SIZE");
    };
    let size: usize = size.parse().context("while reading SIZE")?;
    if size > OFFSCREEN_SIZE {
        bail!("SIZE is at most {OFFSCREEN_SIZE}, the model's offscreen buffer");
    }
    let root = LiberoRoot::in_clone();
    root.check()?;
    let problem = bddl::parse_file(&root.bddl_file(Suite::LiberoObject, task))?;
    let scene = scene::compose(&root, &problem)?;
    let model = MjModel::from_xml_string(&scene.mjcf).context("while compiling the scene")?;
    let states = init_states::load(&root.init_file(Suite::LiberoObject, task))?;
    let layout = StateLayout::free_objects(problem.objects.len());
    let mut data = MjData::new(&model);
    data.qpos_mut()
        .copy_from_slice(&states.row(0)[layout.qpos()]);
    data.forward();
    for _ in 0..SETTLE_STEPS {
        let bias: Vec<f64> = data.qfrc_bias()[..7].to_vec();
        data.ctrl_mut()[..7].copy_from_slice(&bias);
        data.ctrl_mut()[7..9].copy_from_slice(&FINGER_INIT_QPOS);
        data.step();
    }
    let camera = model
        .name_to_id(MjtObjBase::mjOBJ_CAMERA, "agentview")
        .context("the model has no agentview camera")?;
    let mut renderer = MjRenderer::builder()
        .width(size as u32)
        .height(size as u32)
        .build(&model)
        .context("while opening an offscreen (EGL) context")?;
    // robosuite's cameras hide the collision geoms (group 0).
    renderer.opts_mut().geomgroup[0] = 0;
    renderer.set_camera(MjvCamera::new_fixed(camera));
    renderer.sync_data(&mut data)?;
    renderer.render()?;
    renderer
        .save_rgb(out)
        .with_context(|| format!("while writing {out}"))?;
    Ok(())
}
