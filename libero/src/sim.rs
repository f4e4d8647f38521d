//! The MuJoCo side of the controller and the predicates: what [`osc`] and
//! [`predicates`] need, read out of a compiled scene's `MjData` (mujoco-rs
//! 7), and one physics step under the controller as robosuite runs it.
//!
//! [`osc`]: crate::osc
//! [`predicates`]: crate::predicates

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::traits::ModelType;

use crate::osc::{ARM_DOFS, ArmState, Command, OscError, Panda, SUBSTEPS, TorqueLimits};
use crate::predicates::{BodyId, ContactGeoms, ModelNames, SimState, SiteId, SitePose};
use crate::scene::{ARM_ACTUATORS, ARM_INIT_QPOS, EEF_SITE, FINGER_ACTUATORS};

/// The compiled model lacks an element the scene composer writes, or MuJoCo
/// refused a computation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the model has no {kind} {name}")]
    Missing { kind: &'static str, name: String },
    #[error("reading the mass matrix")]
    MassMatrix(#[from] MjDataError),
    #[error(transparent)]
    Osc(#[from] OscError),
}

/// The id of the element of `kind` named `name`.
pub fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize, SimError> {
    model
        .name_to_id(kind, name)
        .ok_or_else(|| SimError::Missing {
            kind: match kind {
                MjtObjBase::mjOBJ_BODY => "body",
                MjtObjBase::mjOBJ_SITE => "site",
                MjtObjBase::mjOBJ_JOINT => "joint",
                MjtObjBase::mjOBJ_ACTUATOR => "actuator",
                MjtObjBase::mjOBJ_GEOM => "geom",
                _ => "element",
            },
            name: name.to_owned(),
        })
}

/// The model's pieces the controller needs, looked up once. The arm's dofs
/// are the model's first seven and its motors the first seven controls, the
/// fingers' servos the next two (the composer's order; tests/scene.rs
/// checks it).
#[derive(Debug, Clone)]
pub struct Arm {
    pub eef_site: usize,
    pub limits: TorqueLimits,
    pub finger_ctrlrange: [[f64; 2]; 2],
    full_m: Vec<f64>,
}

impl Arm {
    pub fn new(model: &MjModel) -> Result<Self, SimError> {
        let eef_site = id(model, MjtObjBase::mjOBJ_SITE, EEF_SITE)?;
        let mut limits = TorqueLimits {
            low: [0.0; 7],
            high: [0.0; 7],
        };
        for (i, name) in ARM_ACTUATORS.iter().enumerate() {
            let a = id(model, MjtObjBase::mjOBJ_ACTUATOR, name)?;
            [limits.low[i], limits.high[i]] = model.actuator_ctrlrange()[a];
        }
        let mut finger_ctrlrange = [[0.0; 2]; 2];
        for (i, name) in FINGER_ACTUATORS.iter().enumerate() {
            finger_ctrlrange[i] =
                model.actuator_ctrlrange()[id(model, MjtObjBase::mjOBJ_ACTUATOR, name)?];
        }
        let nv = model.ffi().nv as usize;
        Ok(Self {
            eef_site,
            limits,
            finger_ctrlrange,
            full_m: vec![0.0; nv * nv],
        })
    }

    /// The arm's state after `mj_step1` (or `mj_forward`).
    pub fn state<M: ModelType>(&mut self, data: &MjData<M>) -> Result<ArmState, SimError> {
        let nv = self.full_m.len().isqrt();
        data.full_m(&mut self.full_m)?;
        let (jacp, jacr) = data.jac_site(true, true, self.eef_site);
        let mut s = ArmState {
            ee_pos: data.site_xpos()[self.eef_site],
            ee_ori: [[0.0; 3]; 3],
            jac_pos: [[0.0; ARM_DOFS]; 3],
            jac_ori: [[0.0; ARM_DOFS]; 3],
            mass_matrix: [[0.0; ARM_DOFS]; ARM_DOFS],
            qpos: [0.0; ARM_DOFS],
            qvel: [0.0; ARM_DOFS],
            bias: [0.0; ARM_DOFS],
        };
        let xmat = data.site_xmat()[self.eef_site];
        for r in 0..3 {
            s.ee_ori[r].copy_from_slice(&xmat[3 * r..3 * r + 3]);
            s.jac_pos[r].copy_from_slice(&jacp[r * nv..r * nv + ARM_DOFS]);
            s.jac_ori[r].copy_from_slice(&jacr[r * nv..r * nv + ARM_DOFS]);
        }
        for r in 0..ARM_DOFS {
            s.mass_matrix[r].copy_from_slice(&self.full_m[r * nv..r * nv + ARM_DOFS]);
        }
        s.qpos.copy_from_slice(&data.qpos()[..ARM_DOFS]);
        s.qvel.copy_from_slice(&data.qvel()[..ARM_DOFS]);
        s.bias.copy_from_slice(&data.qfrc_bias()[..ARM_DOFS]);
        Ok(s)
    }

    /// The controller as LIBERO's evaluation has it when it loads an
    /// initial state: robosuite builds it on reset with the arm at
    /// `init_qpos` (`Robot.reset` -> `_load_controller`, no noise under
    /// `ControlEnv`), then `set_init_state` moves the arm without touching
    /// it. So its nullspace target is `init_qpos` and its goal orientation
    /// the pose there, until the first action that rotates.
    pub fn panda_at_reset<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
    ) -> Result<Panda, SimError> {
        let saved = data.qpos()[..ARM_DOFS].to_vec();
        data.qpos_mut()[..ARM_DOFS].copy_from_slice(&ARM_INIT_QPOS);
        data.forward();
        let s = self.state(data);
        data.qpos_mut()[..ARM_DOFS].copy_from_slice(&saved);
        data.forward();
        Ok(Panda::new(&s?, self.limits, self.finger_ctrlrange))
    }

    /// The controller made where the arm is now, as robosuite makes it on
    /// a reset that leaves the arm where it stands, so a zero action holds.
    pub fn panda_here<M: ModelType>(&mut self, data: &MjData<M>) -> Result<Panda, SimError> {
        let s = self.state(data)?;
        Ok(Panda::new(&s, self.limits, self.finger_ctrlrange))
    }

    /// One physics step under the controller: `mj_step1`, read, control,
    /// `mj_step2` (the state robosuite's `sim.forward()` gives before each
    /// `sim.step()`, computed once). With `action`, its goal is set on this
    /// step's state first, as on the first step of a control step.
    pub fn substep<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
        panda: &mut Panda,
        action: Option<&[f64; 7]>,
    ) -> Result<Command, SimError> {
        data.step1();
        let s = self.state(data)?;
        if let Some(action) = action {
            panda.set_action(&s, action);
        }
        let c = panda.substep(&s)?;
        data.ctrl_mut()[..ARM_DOFS].copy_from_slice(&c.arm_torques);
        data.ctrl_mut()[ARM_DOFS..ARM_DOFS + 2].copy_from_slice(&c.finger_targets);
        data.step2();
        Ok(c)
    }

    /// One LIBERO action: its goal on the first physics step, then
    /// [`SUBSTEPS`] steps in all, each step's controls shown to `on_substep`.
    pub fn act<M: ModelType>(
        &mut self,
        data: &mut MjData<M>,
        panda: &mut Panda,
        action: &[f64; 7],
        mut on_substep: impl FnMut(&Command),
    ) -> Result<(), SimError> {
        on_substep(&self.substep(data, panda, Some(action))?);
        for _ in 1..SUBSTEPS {
            on_substep(&self.substep(data, panda, None)?);
        }
        Ok(())
    }
}

/// [`SimState`] over one model's data.
pub struct Sim<'a, M: ModelType> {
    pub data: &'a MjData<M>,
    pub geoms: &'a ContactGeoms,
}

impl<M: ModelType> std::fmt::Debug for Sim<'_, M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sim").finish_non_exhaustive()
    }
}

/// The contact table of a compiled model, for [`Sim`].
pub fn contact_geoms(model: &MjModel) -> ContactGeoms {
    ContactGeoms::new(model.geom_bodyid(), model.body_rootid(), model.geom_group())
}

/// [`ModelNames`] of a compiled model.
pub struct Names<'a>(pub &'a MjModel);

impl std::fmt::Debug for Names<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_tuple("Names").finish_non_exhaustive()
    }
}

impl ModelNames for Names<'_> {
    fn body(&self, name: &str) -> Option<BodyId> {
        self.0.name_to_id(MjtObjBase::mjOBJ_BODY, name).map(BodyId)
    }

    fn site(&self, name: &str) -> Option<(SiteId, [f64; 3])> {
        let s = self.0.name_to_id(MjtObjBase::mjOBJ_SITE, name)?;
        Some((SiteId(s), self.0.site_size()[s]))
    }
}

impl<M: ModelType> SimState for Sim<'_, M> {
    fn body_pos(&self, body: BodyId) -> [f64; 3] {
        self.data.xpos()[body.0]
    }

    fn site_pose(&self, site: SiteId) -> SitePose {
        let m = self.data.site_xmat()[site.0];
        SitePose {
            pos: self.data.site_xpos()[site.0],
            mat: [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]],
        }
    }

    fn touching(&self, a: BodyId, b: BodyId) -> bool {
        self.geoms.touching(
            self.data.contact().iter().map(|c| [c.geom[0], c.geom[1]]),
            a,
            b,
        )
    }
}
