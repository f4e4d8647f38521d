//! Image observations: the agentview and eye-in-hand cameras rendered
//! offscreen (EGL; Mesa's software renderer on machines without a GPU).
//!
//! A thread that rendered holds EGL state (libglvnd's and Mesa's per-thread
//! records). Left to the thread's exit, that state is freed by a
//! thread-specific-data destructor, and when the thread exits while the
//! process does (a command's thread pool, torn down as `main` returns),
//! that destructor races libEGL's own teardown of every thread's record: a
//! double free, the process aborting after its work was done (3 of about
//! 240 runs of `ata-worker demos --images rgb` on a loaded machine; 0 of 500
//! since). So dropping the cameras releases the dropping thread's EGL state
//! at once.

#![allow(unsafe_code)]

use std::mem::ManuallyDrop;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use mujoco_rs::wrappers::mj_model::traits::ModelType;

use super::scene::IMAGE_SIZE;

/// Cameras of an image observation, in this order (shared with the
/// dataset's camera topics).
pub use ata_common::foxglove::CAMERA_NAMES as CAMERAS;

/// Why images could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(
        "cannot open an offscreen OpenGL context for image observations \
         (on Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"
    )]
    Context(#[source] mujoco_rs::prelude::RendererError),
    #[error("rendering camera {camera} failed")]
    Render {
        camera: &'static str,
        #[source]
        source: mujoco_rs::prelude::RendererError,
    },
    #[error("the model has no camera {0:?}")]
    NoCamera(&'static str),
    #[error("camera {0} rendered no RGB image")]
    NoRgb(&'static str),
}

/// RGB images, row-major, top row first, `IMAGE_SIZE` square, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Images {
    pub agentview: Vec<u8>,
    pub eye_in_hand: Vec<u8>,
}

/// One offscreen renderer serving both cameras of one environment.
pub struct Cameras {
    /// Dropped by hand, before the thread's EGL state is released.
    renderer: ManuallyDrop<MjRenderer>,
    ids: [usize; 2],
}

impl Drop for Cameras {
    fn drop(&mut self) {
        // SAFETY: the renderer is dropped here once and never used again.
        unsafe { ManuallyDrop::drop(&mut self.renderer) };
        release_egl_thread();
    }
}

/// `eglReleaseThread` on the calling thread: makes no context current (so
/// the renderer's context, destroyed while current, is freed now) and
/// frees the thread's EGL records, which its exit would otherwise free.
fn release_egl_thread() {
    // SAFETY: libEGL is already loaded (glutin opened it under this name to
    // make the renderer); opening it again only takes a reference.
    let Ok(egl) = (unsafe { libloading::Library::new("libEGL.so.1") }) else {
        return;
    };
    // SAFETY: EGL 1.2's `EGLBoolean eglReleaseThread(void)`; it may be
    // called on any thread at any time.
    unsafe {
        if let Ok(release) = egl.get::<unsafe extern "C" fn() -> u32>(b"eglReleaseThread\0") {
            release();
        }
    }
}

impl std::fmt::Debug for Cameras {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cameras")
            .field("ids", &self.ids)
            .finish_non_exhaustive()
    }
}

impl Cameras {
    /// The look-alike's two cameras.
    pub fn new(model: &MjModel) -> Result<Self, RenderError> {
        Self::named(model, CAMERAS)
    }

    /// The model's cameras `names`, rendered as an observation's agentview
    /// and eye-in-hand images, in that order (LIBERO names the second
    /// `robot0_eye_in_hand`).
    pub fn named(model: &MjModel, names: [&'static str; 2]) -> Result<Self, RenderError> {
        let mut ids = [0; 2];
        for (slot, name) in names.iter().enumerate() {
            ids[slot] = model
                .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
                .ok_or(RenderError::NoCamera(name))?;
        }
        let renderer = MjRenderer::builder()
            .width(IMAGE_SIZE as u32)
            .height(IMAGE_SIZE as u32)
            .build(model)
            .map_err(RenderError::Context)?;
        Ok(Self {
            renderer: ManuallyDrop::new(renderer),
            ids,
        })
    }

    pub fn render<M: ModelType>(&mut self, data: &mut MjData<M>) -> Result<Images, RenderError> {
        let mut out: [Vec<u8>; 2] = [Vec::new(), Vec::new()];
        for (slot, camera) in CAMERAS.iter().enumerate() {
            let fail = |source| RenderError::Render { camera, source };
            self.renderer
                .set_camera(MjvCamera::new_fixed(self.ids[slot]));
            self.renderer.sync_data(data).map_err(fail)?;
            self.renderer.render().map_err(fail)?;
            // mujoco-rs already flips OpenGL's bottom-up rows into image order.
            out[slot] = self
                .renderer
                .rgb_flat()
                .ok_or(RenderError::NoRgb(camera))?
                .to_vec();
        }
        let [agentview, eye_in_hand] = out;
        Ok(Images {
            agentview,
            eye_in_hand,
        })
    }
}

#[cfg(test)]
mod tests {
    use crate::sim::{Env, ImageObs, SuiteConfig, SuiteModel, Task};

    fn env() -> Env {
        let config = SuiteConfig {
            images: ImageObs::Rgb,
            ..SuiteConfig::default()
        };
        Env::new(SuiteModel::new().unwrap(), config).unwrap()
    }

    fn distinct_colours(rgb: &[u8]) -> usize {
        let mut seen: Vec<&[u8]> = rgb.chunks_exact(3).collect();
        seen.sort_unstable();
        seen.dedup();
        seen.len()
    }

    #[test]
    fn both_cameras_render_the_scene_deterministically() {
        let mut a = env();
        let task = Task::from_name("milk").unwrap();
        let obs = a.reset(task, 3).unwrap();
        let images = obs.images.expect("images configured");
        let n = super::IMAGE_SIZE * super::IMAGE_SIZE * 3;
        assert_eq!(images.agentview.len(), n);
        assert_eq!(images.eye_in_hand.len(), n);
        // A real picture, not a cleared buffer.
        assert!(distinct_colours(&images.agentview) > 50);
        assert!(distinct_colours(&images.eye_in_hand) > 20);
        assert_ne!(images.agentview, images.eye_in_hand);
        // Same state, same pixels; another scene, other pixels.
        let again = a.reset(task, 3).unwrap().images.unwrap();
        assert_eq!(again, images);
        let other = a
            .reset(Task::from_name("ketchup").unwrap(), 3)
            .unwrap()
            .images
            .unwrap();
        assert_ne!(other.agentview, images.agentview);
        // Moving the gripper changes what its own camera sees.
        let moved = a
            .step(&[0.8, 0.0, -0.8, 0.0, 0.0, 0.0, -1.0])
            .unwrap()
            .obs
            .images
            .unwrap();
        assert_ne!(moved.eye_in_hand, other.eye_in_hand);
    }
}
