//! Reads the controller's and the predicates' inputs out of MuJoCo (mujoco-rs
//! 7) for the tests and the benchmark: what the worker's environment will do.

use anyhow::{Context, Result};
use ata_libero::osc::{ARM_DOFS, ArmState, Command, Panda, SUBSTEPS, TorqueLimits};
use ata_libero::predicates::{BodyId, ContactGeoms, ModelNames, SimState, SiteId, SitePose};
use ata_libero::scene::{ARM_ACTUATORS, ARM_INIT_QPOS, EEF_SITE, FINGER_ACTUATORS};
use mujoco_rs::prelude::*;

pub fn id(model: &MjModel, kind: MjtObjBase, name: &str) -> Result<usize> {
    model
        .name_to_id(kind, name)
        .with_context(|| format!("the model has no {kind:?} {name}"))
}

/// The model's pieces the controller needs, looked up once.
pub struct Arm {
    pub eef_site: usize,
    pub limits: TorqueLimits,
    pub finger_ctrlrange: [[f64; 2]; 2],
    full_m: Vec<f64>,
}

impl Arm {
    pub fn new(model: &MjModel) -> Result<Self> {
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

    /// The arm's state after `mj_step1` (or `mj_forward`). The arm's dofs
    /// are 0..7 (tests/scene.rs checks it).
    pub fn state(&mut self, data: &MjData<&MjModel>) -> Result<ArmState> {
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
    pub fn panda_at_reset(&mut self, data: &mut MjData<&MjModel>) -> Result<Panda> {
        let saved = data.qpos()[..ARM_DOFS].to_vec();
        data.qpos_mut()[..ARM_DOFS].copy_from_slice(&ARM_INIT_QPOS);
        data.forward();
        let s = self.state(data)?;
        data.qpos_mut()[..ARM_DOFS].copy_from_slice(&saved);
        data.forward();
        Ok(Panda::new(&s, self.limits, self.finger_ctrlrange))
    }

    /// The controller made where the arm is now, as robosuite makes it on
    /// a reset that leaves the arm where it stands: the controller tests'
    /// start, so a zero action holds.
    pub fn panda_here(&mut self, data: &MjData<&MjModel>) -> Result<Panda> {
        let s = self.state(data)?;
        Ok(Panda::new(&s, self.limits, self.finger_ctrlrange))
    }

    /// One physics step under the controller: `mj_step1`, read, control,
    /// `mj_step2` (the state robosuite's `sim.forward()` gives before each
    /// `sim.step()`, computed once).
    pub fn substep(&mut self, data: &mut MjData<&MjModel>, panda: &mut Panda) -> Result<Command> {
        data.step1();
        let s = self.state(data)?;
        let c = panda.substep(&s)?;
        data.ctrl_mut()[..7].copy_from_slice(&c.arm_torques);
        data.ctrl_mut()[7..9].copy_from_slice(&c.finger_targets);
        data.step2();
        Ok(c)
    }

    /// One LIBERO action: the goal on the first physics step, 25 steps.
    pub fn act(
        &mut self,
        data: &mut MjData<&MjModel>,
        panda: &mut Panda,
        action: &[f64; 7],
    ) -> Result<()> {
        data.step1();
        let s = self.state(data)?;
        panda.set_action(&s, action);
        let c = panda.substep(&s)?;
        data.ctrl_mut()[..7].copy_from_slice(&c.arm_torques);
        data.ctrl_mut()[7..9].copy_from_slice(&c.finger_targets);
        data.step2();
        for _ in 1..SUBSTEPS {
            self.substep(data, panda)?;
        }
        Ok(())
    }
}

/// [`SimState`] over one model's data.
pub struct Sim<'a> {
    pub data: &'a MjData<&'a MjModel>,
    pub geoms: &'a ContactGeoms,
}

pub fn contact_geoms(model: &MjModel) -> ContactGeoms {
    ContactGeoms::new(model.geom_bodyid(), model.body_rootid(), model.geom_group())
}

/// [`ModelNames`] of a compiled model.
pub struct Names<'a>(pub &'a MjModel);

impl ModelNames for Names<'_> {
    fn body(&self, name: &str) -> Option<BodyId> {
        self.0.name_to_id(MjtObjBase::mjOBJ_BODY, name).map(BodyId)
    }

    fn site(&self, name: &str) -> Option<(SiteId, [f64; 3])> {
        let s = self.0.name_to_id(MjtObjBase::mjOBJ_SITE, name)?;
        Some((SiteId(s), self.0.site_size()[s]))
    }
}

impl SimState for Sim<'_> {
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
