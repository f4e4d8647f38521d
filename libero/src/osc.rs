//! robosuite 1.4.0's `OSC_POSE` controller and its Panda gripper mapping,
//! the way LIBERO drives the arm, as pure computations on what MuJoCo gives:
//! no MuJoCo is linked here. The caller reads the end-effector site, its
//! Jacobians, the arm's block of the mass matrix and the bias forces after
//! MuJoCo's position and velocity stages (`mj_step1`, or `mj_forward`), asks
//! for the torques, writes them to the motors and finishes the step
//! (`mj_step2`).
//!
//! One LIBERO action is 7 numbers, `[dx dy dz dax day daz grip]` in
//! [-1, 1], held for one control step of 1/20 s, which is [`SUBSTEPS`] = 25
//! physics steps of 0.002 s. The goal is set once per action from the pose
//! at that time ([`Panda::set_action`]), the torques are recomputed on
//! every physics step ([`Panda::substep`]), as robosuite's `SingleArm.control`
//! does (`robots/single_arm.py`: `set_goal` only when `policy_step`,
//! `run_controller` on each of the 25 steps of `environments/base.py`'s
//! `step`).
//!
//! ```
//! use ata_libero::osc::{ArmState, Panda, TorqueLimits, SUBSTEPS};
//! # fn arm() -> ArmState {
//! #     let mut s = ArmState { ee_pos: [0.0; 3], ee_ori: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
//! #         jac_pos: [[0.0; 7]; 3], jac_ori: [[0.0; 7]; 3], mass_matrix: [[0.0; 7]; 7],
//! #         qpos: [0.0; 7], qvel: [0.0; 7], bias: [0.0; 7] };
//! #     for i in 0..3 { s.jac_pos[i][i] = 1.0; s.jac_ori[i][i + 3] = 1.0; }
//! #     for i in 0..7 { s.mass_matrix[i][i] = 1.0; }
//! #     s
//! # }
//! # fn main() -> Result<(), ata_libero::osc::OscError> {
//! let state = arm(); // read from MuJoCo after mj_step1
//! let mut panda = Panda::new(&state, TorqueLimits::PANDA, [[0.0, 0.04], [-0.04, 0.0]]);
//! panda.set_action(&state, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]);
//! for _ in 0..SUBSTEPS {
//!     let command = panda.substep(&state)?; // re-read the state each step
//!     // ctrl[0..7] = command.arm_torques, ctrl[7..9] = command.finger_targets; mj_step2
//!     # let _ = command;
//! }
//! # Ok(()) }
//! ```

mod matrix;

use matrix::{inverse, mul, mul_vec, pinv_symmetric, transpose};

/// The Panda's arm joints; their dofs are the controller's (`joint_indexes`).
pub const ARM_DOFS: usize = 7;
/// `osc_pose.json` `kp`, the same on all six axes.
pub const KP: f64 = 150.0;
/// `osc_pose.json` `damping_ratio`: critically damped.
pub const DAMPING_RATIO: f64 = 1.0;
/// The nullspace posture gain (`control_utils.nullspace_torques`, its
/// default `joint_kp=10`; `OperationalSpaceController` never passes another).
pub const NULLSPACE_KP: f64 = 10.0;
/// `osc_pose.json` `input_max` / `input_min`: the action's range.
pub const INPUT_MAX: f64 = 1.0;
pub const INPUT_MIN: f64 = -1.0;
/// `osc_pose.json` `output_max` (metres, then radians, per action); the
/// minimum is its negative.
pub const OUTPUT_MAX: [f64; 6] = [0.05, 0.05, 0.05, 0.5, 0.5, 0.5];
/// LIBERO's `control_freq` (`envs/env_wrapper.py`, `ControlEnv`), Hz.
pub const CONTROL_FREQ: f64 = 20.0;
/// Physics steps per action: `int(control_timestep / model_timestep)` =
/// (1/20) / 0.002 (`environments/base.py`, `step`; `macros.SIMULATION_TIMESTEP`).
pub const SUBSTEPS: usize = 25;
/// How far the gripper's normalized command moves per physics step
/// (`PandaGripper.speed`).
pub const GRIPPER_SPEED: f64 = 0.01;

/// `kd = 2 sqrt(kp) * damping_ratio` (`OperationalSpaceController.__init__`),
/// about 24.49.
pub fn kd() -> f64 {
    2.0 * KP.sqrt() * DAMPING_RATIO
}

/// The nullspace damping, `2 sqrt(joint_kp)` (`nullspace_torques`).
pub fn nullspace_kd() -> f64 {
    NULLSPACE_KP.sqrt() * 2.0
}

/// A rotation matrix, rows first (MuJoCo's `site_xmat` as `[[r00 r01 r02] ...]`).
pub type Mat3 = [[f64; 3]; 3];

/// What the controller reads on each physics step: robosuite's
/// `Controller.update` (`controllers/base_controller.py`) after
/// `sim.forward()`.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmState {
    /// `site_xpos` of the end-effector site, `gripper0_grip_site`
    /// (`SingleArm._load_controller`: `eef_name = gripper.important_sites["grip_site"]`).
    pub ee_pos: [f64; 3],
    /// That site's `site_xmat`.
    pub ee_ori: Mat3,
    /// `mj_jacSite` of that site, the arm's seven columns (`[:, qvel_index]`).
    pub jac_pos: [[f64; ARM_DOFS]; 3],
    pub jac_ori: [[f64; ARM_DOFS]; 3],
    /// `mj_fullM`, the arm's rows and columns.
    pub mass_matrix: [[f64; ARM_DOFS]; ARM_DOFS],
    pub qpos: [f64; ARM_DOFS],
    pub qvel: [f64; ARM_DOFS],
    /// `qfrc_bias` of the arm's dofs: gravity and Coriolis, robosuite's
    /// `torque_compensation`.
    pub bias: [f64; ARM_DOFS],
}

impl ArmState {
    /// The site's linear velocity as robosuite reads it:
    /// `get_site_xvelp = jacp @ qvel` (`utils/binding_utils.py`), over all
    /// dofs; the site's Jacobian is zero outside the arm's (the fingers and
    /// the objects do not move it), so the arm's columns give the same.
    pub fn ee_vel(&self) -> [f64; 3] {
        mul_vec(&self.jac_pos, &self.qvel)
    }

    /// The angular velocity, `get_site_xvelr = jacr @ qvel`.
    pub fn ee_ang_vel(&self) -> [f64; 3] {
        mul_vec(&self.jac_ori, &self.qvel)
    }
}

/// The torque clip: the arm motors' `ctrlrange` (`Robot.torque_limits`,
/// applied in `SingleArm.control` and again by `Controller.clip_torques`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorqueLimits {
    pub low: [f64; ARM_DOFS],
    pub high: [f64; ARM_DOFS],
}

impl TorqueLimits {
    /// robot.xml's `torq_j1..7`: +-80 N m on joints 1-5, +-12 on 6-7.
    pub const PANDA: Self = Self {
        low: [-80.0, -80.0, -80.0, -80.0, -80.0, -12.0, -12.0],
        high: [80.0, 80.0, 80.0, 80.0, 80.0, 12.0, 12.0],
    };
}

/// The controller cannot compute torques.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OscError {
    /// `np.linalg.inv` would raise here; MuJoCo's mass matrix is positive
    /// definite, so this means the state was not read after `mj_step1`.
    #[error("the arm's mass matrix is singular")]
    SingularMassMatrix,
}

/// robosuite's `OperationalSpaceController` as `osc_pose.json` configures
/// it for LIBERO: fixed impedance, delta input, position and orientation
/// uncoupled, no interpolator, no position or orientation limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Osc {
    goal_pos: [f64; 3],
    goal_ori: Mat3,
    initial_joint: [f64; ARM_DOFS],
    limits: TorqueLimits,
}

impl Osc {
    /// A controller created at `state`: the nullspace target is its joint
    /// angles and the goal its pose (`Controller.__init__` stores
    /// `initial_joint`, `initial_ee_pos`, `initial_ee_ori_mat`; the OSC's
    /// goal starts there). robosuite creates it on every reset
    /// (`Robot.reset` -> `_load_controller`), with the arm at `init_qpos`.
    pub fn new(state: &ArmState, limits: TorqueLimits) -> Self {
        Self {
            goal_pos: state.ee_pos,
            goal_ori: state.ee_ori,
            initial_joint: state.qpos,
            limits,
        }
    }

    pub fn goal_pos(&self) -> [f64; 3] {
        self.goal_pos
    }

    pub fn goal_ori(&self) -> Mat3 {
        self.goal_ori
    }

    /// The joint angles the nullspace torques pull toward.
    pub fn initial_joint(&self) -> [f64; ARM_DOFS] {
        self.initial_joint
    }

    /// `Controller.scale_action`: clip to [-1, 1], then
    /// `(a - (in_max + in_min)/2) * |out_max - out_min| / |in_max - in_min| + (out_max + out_min)/2`,
    /// i.e. 0.05 m and 0.5 rad per unit.
    pub fn scale_action(delta: &[f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (i, o) in out.iter_mut().enumerate() {
            let (out_max, out_min) = (OUTPUT_MAX[i], -OUTPUT_MAX[i]);
            let scale = (out_max - out_min).abs() / (INPUT_MAX - INPUT_MIN).abs();
            let output_transform = (out_max + out_min) / 2.0;
            let input_transform = (INPUT_MAX + INPUT_MIN) / 2.0;
            let a = delta[i].clamp(INPUT_MIN, INPUT_MAX);
            *o = (a - input_transform) * scale + output_transform;
        }
        out
    }

    /// `OperationalSpaceController.set_goal` for a delta action, on a policy
    /// step: `goal_pos = ee_pos + scaled[..3]` (`control_utils.set_goal_position`),
    /// and, only if some rotation component is nonzero (`math.isclose(x, 0.0)`
    /// with its default tolerances is `x == 0`), `goal_ori = R(scaled[3..]) @ ee_ori`
    /// (`set_goal_orientation`); a zero rotation keeps the previous goal
    /// orientation, not the current one.
    pub fn set_goal(&mut self, state: &ArmState, delta: &[f64; 6]) {
        let scaled = Self::scale_action(delta);
        let rotation = [scaled[3], scaled[4], scaled[5]];
        if rotation.iter().any(|&x| x != 0.0) {
            let r = quat2mat(axisangle2quat(rotation));
            self.goal_ori = mul(&r, &state.ee_ori);
        }
        for (i, g) in self.goal_pos.iter_mut().enumerate() {
            *g = state.ee_pos[i] + scaled[i];
        }
    }

    /// `OperationalSpaceController.run_controller` on `state`, clipped to
    /// the torque limits (`SingleArm.control`):
    ///
    /// - `F = kp (goal_pos - ee_pos) - kd ee_vel`,
    ///   `T = kp orientation_error(goal_ori, ee_ori) - kd ee_ang_vel`;
    /// - `opspace_matrices`: `Minv = inv(M)`, `lambda_pos = pinv(Jp Minv Jp^T)`,
    ///   `lambda_ori = pinv(Jr Minv Jr^T)`, `lambda = pinv(J Minv J^T)`,
    ///   `N = I - Minv J^T lambda J`;
    /// - uncoupled: `tau = J^T [lambda_pos F; lambda_ori T] + qfrc_bias`;
    /// - `nullspace_torques`: `tau += N^T M (10 (q0 - q) - 2 sqrt(10) qdot)`.
    pub fn torques(&self, state: &ArmState) -> Result<[f64; ARM_DOFS], OscError> {
        let (kp, kd) = (KP, kd());
        let ee_vel = state.ee_vel();
        let ee_ang_vel = state.ee_ang_vel();
        let ori_error = orientation_error(&self.goal_ori, &state.ee_ori);
        let mut force = [0.0; 3];
        let mut torque = [0.0; 3];
        for i in 0..3 {
            force[i] = (self.goal_pos[i] - state.ee_pos[i]) * kp + (-ee_vel[i]) * kd;
            torque[i] = ori_error[i] * kp + (-ee_ang_vel[i]) * kd;
        }

        let m = &state.mass_matrix;
        let m_inv = inverse(m).ok_or(OscError::SingularMassMatrix)?;
        let mut jac = [[0.0; ARM_DOFS]; 6];
        jac[..3].copy_from_slice(&state.jac_pos);
        jac[3..].copy_from_slice(&state.jac_ori);
        let lambda_pos = pinv_symmetric(&mul(
            &mul(&state.jac_pos, &m_inv),
            &transpose(&state.jac_pos),
        ));
        let lambda_ori = pinv_symmetric(&mul(
            &mul(&state.jac_ori, &m_inv),
            &transpose(&state.jac_ori),
        ));
        let jac_t = transpose(&jac);
        let lambda_full = pinv_symmetric(&mul(&mul(&jac, &m_inv), &jac_t));
        let jbar = mul(&mul(&m_inv, &jac_t), &lambda_full);
        let jbar_j = mul(&jbar, &jac);
        let mut nullspace = [[0.0; ARM_DOFS]; ARM_DOFS];
        for (i, row) in nullspace.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = if i == j { 1.0 } else { 0.0 } - jbar_j[i][j];
            }
        }

        let f = mul_vec(&lambda_pos, &force);
        let t = mul_vec(&lambda_ori, &torque);
        let wrench = [f[0], f[1], f[2], t[0], t[1], t[2]];
        let mut tau = mul_vec(&jac_t, &wrench);
        for (x, b) in tau.iter_mut().zip(&state.bias) {
            *x += b;
        }

        let joint_kv = nullspace_kd();
        let mut posture = [0.0; ARM_DOFS];
        for (i, p) in posture.iter_mut().enumerate() {
            *p = NULLSPACE_KP * (self.initial_joint[i] - state.qpos[i]) - joint_kv * state.qvel[i];
        }
        let pose_torques = mul_vec(m, &posture);
        let null_torques = mul_vec(&transpose(&nullspace), &pose_torques);
        for (i, x) in tau.iter_mut().enumerate() {
            *x = (*x + null_torques[i]).clamp(self.limits.low[i], self.limits.high[i]);
        }
        Ok(tau)
    }
}

/// `control_utils.orientation_error(desired, current)`: half the sum of
/// `current[:, i] x desired[:, i]` over the three columns, an axis times
/// (the sine of) the angle of the rotation from current to desired.
pub fn orientation_error(desired: &Mat3, current: &Mat3) -> [f64; 3] {
    let mut error = [0.0; 3];
    for col in 0..3 {
        let c = [current[0][col], current[1][col], current[2][col]];
        let d = [desired[0][col], desired[1][col], desired[2][col]];
        let cross = [
            c[1] * d[2] - c[2] * d[1],
            c[2] * d[0] - c[0] * d[2],
            c[0] * d[1] - c[1] * d[0],
        ];
        for (e, x) in error.iter_mut().zip(cross) {
            *e += x;
        }
    }
    error.map(|e| 0.5 * e)
}

/// `transform_utils.axisangle2quat`: (x, y, z, w); the identity when the
/// angle is zero (`math.isclose(angle, 0.0)`, i.e. exactly zero).
fn axisangle2quat(vec: [f64; 3]) -> [f64; 4] {
    let angle = vec.iter().map(|x| x * x).sum::<f64>().sqrt();
    if angle == 0.0 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let (s, c) = (angle / 2.0).sin_cos();
    [
        vec[0] / angle * s,
        vec[1] / angle * s,
        vec[2] / angle * s,
        c,
    ]
}

/// `transform_utils.quat2mat` of an (x, y, z, w) quaternion, with its
/// precision: it converts the quaternion to float32 (`astype(np.float32)`)
/// and runs under numba (`jit_decorator`, `macros.ENABLE_NUMBA = True`), so
/// the scaled quaternion and its outer product are float32, the diagonal
/// `1.0 - a - b` is float64 of float32 terms and the off-diagonal sums are
/// float32. The goal rotation thus differs from the exact one by about
/// 1e-7 rad, as robosuite's does.
fn quat2mat(xyzw: [f64; 4]) -> Mat3 {
    let q32 = [
        xyzw[3] as f32,
        xyzw[0] as f32,
        xyzw[1] as f32,
        xyzw[2] as f32,
    ];
    let n: f32 = q32.iter().map(|x| x * x).sum();
    if f64::from(n) < 4.0 * f64::EPSILON {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let s = (2.0 / f64::from(n)).sqrt();
    let q = q32.map(|x| (f64::from(x) * s) as f32);
    let q2 = |i: usize, j: usize| q[i] * q[j];
    let d = |a: f32, b: f32| 1.0 - f64::from(a) - f64::from(b);
    let o = |a: f32, b: f32, sign: f32| f64::from(a + sign * b);
    [
        [
            d(q2(2, 2), q2(3, 3)),
            o(q2(1, 2), q2(3, 0), -1.0),
            o(q2(1, 3), q2(2, 0), 1.0),
        ],
        [
            o(q2(1, 2), q2(3, 0), 1.0),
            d(q2(1, 1), q2(3, 3)),
            o(q2(2, 3), q2(1, 0), -1.0),
        ],
        [
            o(q2(1, 3), q2(2, 0), -1.0),
            o(q2(2, 3), q2(1, 0), 1.0),
            d(q2(1, 1), q2(2, 2)),
        ],
    ]
}

/// robosuite's `PandaGripper` driven through `Manipulator.grip_action`: one
/// action number whose sign moves a two-finger command in [-1, 1] by
/// [`GRIPPER_SPEED`] per physics step, mapped onto each finger servo's
/// `ctrlrange`. +1 closes, -1 opens, 0 holds.
#[derive(Debug, Clone, PartialEq)]
pub struct PandaGripper {
    /// `current_action`, `np.zeros(1)` when the gripper model is built (on
    /// every reset, `hard_reset=True`), so both fingers start at mid-range.
    current: [f64; 2],
    ctrlrange: [[f64; 2]; 2],
}

impl PandaGripper {
    /// `ctrlrange` of the two finger actuators in order (panda_gripper.xml:
    /// [0, 0.04] and [-0.04, 0]).
    pub fn new(ctrlrange: [[f64; 2]; 2]) -> Self {
        Self {
            current: [0.0; 2],
            ctrlrange,
        }
    }

    /// One physics step: `current = clip(current + [-1, 1] * speed * sign(a), -1, 1)`
    /// (`PandaGripper.format_action`), then each finger's target
    /// `bias + weight * current` with `bias`, `weight` the mid-point and
    /// half-width of its ctrlrange (`grip_action`). A NaN action holds here;
    /// numpy's `sign` would write NaN into the controls.
    pub fn targets(&mut self, action: f64) -> [f64; 2] {
        let sign = if action > 0.0 {
            1.0
        } else if action < 0.0 {
            -1.0
        } else {
            0.0
        };
        let direction = [-1.0, 1.0];
        let mut out = [0.0; 2];
        for i in 0..2 {
            self.current[i] =
                (self.current[i] + direction[i] * GRIPPER_SPEED * sign).clamp(-1.0, 1.0);
            let [low, high] = self.ctrlrange[i];
            let bias = 0.5 * (high + low);
            let weight = 0.5 * (high - low);
            out[i] = bias + weight * self.current[i];
        }
        out
    }
}

/// What to write into MuJoCo's `ctrl` for one physics step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The seven arm motors (`robot0_torq_j1..7`), N m, already clipped.
    pub arm_torques: [f64; ARM_DOFS],
    /// The two finger servos' position targets, metres.
    pub finger_targets: [f64; 2],
}

/// The arm's controller and the gripper, fed LIBERO's 7-D action.
#[derive(Debug, Clone, PartialEq)]
pub struct Panda {
    pub osc: Osc,
    pub gripper: PandaGripper,
    grip: f64,
}

impl Panda {
    /// At reset: see [`Osc::new`] and [`PandaGripper::new`].
    pub fn new(state: &ArmState, limits: TorqueLimits, finger_ctrlrange: [[f64; 2]; 2]) -> Self {
        Self {
            osc: Osc::new(state, limits),
            gripper: PandaGripper::new(finger_ctrlrange),
            grip: 0.0,
        }
    }

    /// A new action, on the first physics step of a control step, before
    /// that step's [`Panda::substep`]: the arm's goal from `state`, the
    /// gripper's number kept for all 25 steps.
    pub fn set_action(&mut self, state: &ArmState, action: &[f64; 7]) {
        let [dx, dy, dz, ax, ay, az, grip] = *action;
        self.osc.set_goal(state, &[dx, dy, dz, ax, ay, az]);
        self.grip = grip;
    }

    /// One physics step's controls from `state` read on that step.
    pub fn substep(&mut self, state: &ArmState) -> Result<Command, OscError> {
        Ok(Command {
            arm_torques: self.osc.torques(state)?,
            finger_targets: self.gripper.targets(self.grip),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const I3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    /// An arm whose first six joints move the site along and about x, y, z
    /// with unit mass: `J = [I6 0]`, `M = I7`, so `lambda = I` and the
    /// torques are the wrench itself.
    fn unit_arm() -> ArmState {
        let mut s = ArmState {
            ee_pos: [0.1, 0.2, 0.3],
            ee_ori: I3,
            jac_pos: [[0.0; 7]; 3],
            jac_ori: [[0.0; 7]; 3],
            mass_matrix: [[0.0; 7]; 7],
            qpos: [0.0; 7],
            qvel: [0.0; 7],
            bias: [0.0; 7],
        };
        for i in 0..3 {
            s.jac_pos[i][i] = 1.0;
            s.jac_ori[i][i + 3] = 1.0;
        }
        for i in 0..7 {
            s.mass_matrix[i][i] = 1.0;
        }
        s
    }

    #[test]
    fn gains_are_osc_pose_json() {
        assert_eq!(KP, 150.0);
        assert!((kd() - 24.494_897_427_831_78).abs() < 1e-12);
        assert!((nullspace_kd() - 6.324_555_320_336_759).abs() < 1e-12);
    }

    #[test]
    fn actions_scale_to_five_centimetres_and_half_a_radian_and_clip() {
        let s = Osc::scale_action(&[1.0, -0.5, 2.0, 0.2, -3.0, 0.0]);
        let expected = [0.05, -0.025, 0.05, 0.1, -0.5, 0.0];
        assert!(
            s.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-15),
            "{s:?}"
        );
    }

    #[test]
    fn torques_are_kp_error_minus_kd_velocity_plus_bias_on_a_unit_arm() {
        let mut s = unit_arm();
        let mut osc = Osc::new(&s, TorqueLimits::PANDA);
        osc.set_goal(&s, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        s.qvel[1] = 0.2; // the site moves along y at 0.2 m/s
        s.bias = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
        let tau = osc.torques(&s).expect("invertible");
        // The nullspace is joint 7 alone, which is at q0 with no speed.
        let expected = [
            150.0 * 0.05 + 1.0,
            -kd() * 0.2 + 2.0,
            3.0,
            4.0,
            5.0,
            6.0,
            7.0,
        ];
        assert!(
            tau.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-9),
            "{tau:?}"
        );
    }

    #[test]
    fn the_nullspace_pulls_the_redundant_joint_home_and_torques_clip() {
        let mut s = unit_arm();
        let osc = Osc::new(&s, TorqueLimits::PANDA);
        s.qpos[6] = 0.1;
        s.qvel[6] = -0.05;
        let tau = osc.torques(&s).expect("invertible");
        let expected = NULLSPACE_KP * -0.1 - nullspace_kd() * -0.05;
        assert!((tau[6] - expected).abs() < 1e-12, "{tau:?}");
        assert!(tau[..6].iter().all(|t| t.abs() < 1e-12));
        s.bias[0] = 500.0;
        s.bias[5] = -500.0;
        let tau = osc.torques(&s).expect("invertible");
        assert_eq!((tau[0], tau[5]), (80.0, -12.0));
    }

    #[test]
    fn a_rotation_goal_is_the_axis_angle_applied_to_the_current_orientation() {
        let s = unit_arm();
        let mut osc = Osc::new(&s, TorqueLimits::PANDA);
        // 0.5 about z (action 1.0).
        osc.set_goal(&s, &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let (sin, cos) = 0.5_f64.sin_cos();
        let expected = [[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]];
        let g = osc.goal_ori();
        assert!(
            g.iter()
                .flatten()
                .zip(expected.iter().flatten())
                .all(|(a, b)| (a - b).abs() < 1e-6),
            "{g:?}"
        );
        // The error from the current orientation points along z, sin(0.5) long.
        let e = orientation_error(&g, &s.ee_ori);
        assert!(
            e[0].abs() < 1e-7 && e[1].abs() < 1e-7 && (e[2] - sin).abs() < 1e-6,
            "{e:?}"
        );
        // A zero rotation keeps the goal orientation, a translation moves the position goal.
        let mut moved = s.clone();
        moved.ee_ori = I3;
        moved.ee_pos = [0.0; 3];
        osc.set_goal(&moved, &[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(osc.goal_ori(), g);
        assert_eq!(osc.goal_pos(), [0.0, 0.05, 0.0]);
    }

    #[test]
    fn the_gripper_closes_on_plus_one_opens_on_minus_one_at_one_percent_a_step() {
        let mut g = PandaGripper::new([[0.0, 0.04], [-0.04, 0.0]]);
        let t = g.targets(1.0);
        assert!(
            (t[0] - 0.0198).abs() < 1e-12 && (t[1] + 0.0198).abs() < 1e-12,
            "{t:?}"
        );
        for _ in 0..200 {
            g.targets(0.3);
        }
        assert_eq!(g.targets(1.0), [0.0, 0.0]);
        assert_eq!(g.targets(0.0), [0.0, 0.0]);
        for _ in 0..199 {
            g.targets(-0.01);
        }
        let t = g.targets(-1.0);
        assert!(
            (t[0] - 0.04).abs() < 1e-12 && (t[1] + 0.04).abs() < 1e-12,
            "{t:?}"
        );
    }
}
