//! The scripted expert that makes the demonstrations: a closed-loop state
//! machine on privileged state (object and basket poses), with Gaussian
//! action noise so demonstrations vary as human ones do, and optionally
//! perturbations of what it executes that its labels correct (DART).

use ata_common::rng::Rng;
use ata_common::seed::derive_seed;
use serde::{Deserialize, Serialize};

use super::env::{Env, Observation, POS_SCALE, ROT_SCALE};
use super::math::{quat_conj, quat_from_yaw, quat_mul, rotvec_of, wrap, yaw_of};
use super::scene::{BASKET_FLOOR, FINGER_OPEN};

/// How the expert moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExpertConfig {
    /// Standard deviation of the Gaussian noise added to translation actions.
    pub noise: f64,
    /// Standard deviation of the noise added to each rotation action.
    pub rot_noise: f64,
    /// Height of the end effector while carrying, metres above the table.
    pub carry_height: f64,
    /// Height above the grasp point from which the gripper descends.
    pub approach_height: f64,
    /// Largest translation action magnitude per axis (1.0 = 5 cm per step).
    pub max_speed: f64,
    /// When the closed gripper starts to lift (a dataset written before the
    /// rule existed has no such field and was made with `wait`; `wait` is
    /// not written, so its datasets stay byte for byte what they were).
    #[serde(skip_serializing_if = "GraspRule::is_wait")]
    pub grasp: GraspRule,
    /// How close to the point above the object the gripper must come
    /// before it descends, metres (its yaw within 0.05 rad per centimetre
    /// of it). The suite's 1 cm makes the expert slow to a near stop there, which a cloned policy mistakes for the stop at
    /// the grasp and closes in mid-air (docs/learner.md); 3 cm or more
    /// passes through at speed. Not written at the suite's value, so its
    /// datasets stay byte for byte what they were.
    #[serde(skip_serializing_if = "is_suite_approach_tolerance")]
    pub approach_tolerance: f64,
    /// Whether phases change at rest at each waypoint (the suite's) or
    /// while the gripper still moves towards it; not written at the
    /// suite's, so its datasets stay byte for byte what they were.
    #[serde(skip_serializing_if = "Switches::is_at_rest")]
    pub switches: Switches,
    /// Standard deviation (action units: 1.0 = 5 cm) of a slowly varying
    /// offset added to the translation the expert *executes* in free
    /// motion (approach, transport, lowering into the basket), while
    /// the demonstration records the action it chose: the data then holds
    /// states off the expert's own path, each labelled with the way back
    /// (DART, Laskey et al. 2017). 0, the default, executes what it
    /// records, and is not written.
    #[serde(skip_serializing_if = "is_zero")]
    pub perturb: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// Step-to-step correlation of the executed perturbation: about half a
/// second (ten control steps) before it forgets its direction.
const PERTURB_CORRELATION: f64 = 0.9;
/// Distance (metres) over which the perturbation fades linearly to nothing
/// as the gripper nears its waypoint's tolerance, so the expert reaches
/// it and changes phase from an unperturbed approach instead of hovering
/// off it, labelled with the phase that should end.
const PERTURB_FADE: f64 = 0.05;

/// The share of the perturbation executed at `margin` metres outside the
/// waypoint's tolerance.
fn fade(margin: f64) -> f64 {
    (margin / PERTURB_FADE).clamp(0.0, 1.0)
}

/// The suite's approach tolerance (1 cm).
pub const APPROACH_TOLERANCE: f64 = 0.01;

fn is_suite_approach_tolerance(t: &f64) -> bool {
    *t == APPROACH_TOLERANCE
}

/// When the expert lifts after closing its fingers (the protocol's, so a
/// demos job can name it).
pub use ata_common::protocol::jobs::GraspRule;

/// Where the expert changes phase (the protocol's, so a demos job can name
/// it).
pub use ata_common::protocol::jobs::Switches;

/// Tolerances of the phase changes, metres: how close to its waypoint the
/// gripper must come before the next phase starts.
#[derive(Debug, Clone, Copy)]
struct Tolerances {
    /// To the point above the object (and whether the descent starts from
    /// the observation that reaches it, rather than one step later).
    approach: f64,
    pass_through: bool,
    /// To the grasp point.
    grasp: f64,
    /// To the point above the basket, at carrying height.
    basket: f64,
    /// To the release point in the basket.
    release: f64,
}

impl Tolerances {
    fn of(c: &ExpertConfig) -> Self {
        match c.switches {
            Switches::AtRest => Self {
                approach: c.approach_tolerance,
                pass_through: c.approach_tolerance != APPROACH_TOLERANCE,
                grasp: 0.006,
                basket: 0.015,
                release: 0.01,
            },
            Switches::InMotion => Self {
                approach: c.approach_tolerance.max(0.03),
                pass_through: true,
                grasp: 0.015,
                basket: 0.03,
                release: 0.025,
            },
        }
    }
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            noise: 0.1,
            rot_noise: 0.05,
            carry_height: 0.25,
            approach_height: 0.08,
            max_speed: 0.6,
            grasp: GraspRule::default(),
            approach_tolerance: APPROACH_TOLERANCE,
            switches: Switches::AtRest,
            perturb: 0.0,
        }
    }
}

/// The phases of one pick and place, each with only its own state.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Above the object, open, aligned in yaw.
    Approach,
    /// Straight down to the grasp height; counts control steps, since a
    /// blocked descent closes where it is.
    Descend { steps: u32 },
    /// Fingers closing at a fixed point; counts control steps and keeps
    /// the fingers' last opening, to see them settle.
    Close {
        steps: u32,
        at: [f64; 3],
        fingers: [f64; 2],
    },
    /// Straight up to carry height.
    Lift,
    /// Over the basket at carry height.
    Transport,
    /// Down into the basket.
    Lower,
    /// Fingers opening at a fixed point, then up.
    Release { steps: u32, at: [f64; 3] },
}

/// The expert for one episode.
#[derive(Debug, Clone)]
pub struct Expert {
    config: ExpertConfig,
    rng: Rng,
    phase: Phase,
    retries: u32,
    /// The executed perturbation's own stream (so an unperturbed expert
    /// draws exactly what it always drew), its current offset, and
    /// how much of it the last action takes (0 outside free motion).
    perturb_rng: Rng,
    offset: [f64; 3],
    perturb_share: f64,
}

/// Steps the fingers get to close (0.4 s) or open.
const GRIP_STEPS: u32 = 8;
/// Finger travel per step (metres) below which closed fingers have settled.
const SETTLED: f64 = 0.001;
/// Steps of descent after which the expert closes wherever it is (1 s).
const DESCEND_STEPS: u32 = 20;

impl Expert {
    pub fn new(config: ExpertConfig, seed: u64) -> Self {
        Self {
            config,
            rng: Rng::new(seed),
            phase: Phase::Approach,
            retries: 0,
            perturb_rng: Rng::new(derive_seed(seed, &["perturb"])),
            offset: [0.0; 3],
            perturb_share: 0.0,
        }
    }

    /// What the environment is given for the action `chosen` (the one
    /// [`act`](Self::act) returned, and the demonstration records): the
    /// same action, its translation offset in free motion when the
    /// expert is perturbed (fading to none at the waypoint). Call
    /// once per step.
    pub fn execute(&mut self, chosen: &[f64; 7]) -> [f64; 7] {
        let sd = self.config.perturb;
        if sd == 0.0 {
            return *chosen;
        }
        let rho = PERTURB_CORRELATION;
        let innovation = sd * (1.0 - rho * rho).sqrt();
        for o in &mut self.offset {
            *o = rho * *o + innovation * self.perturb_rng.normal();
        }
        let mut executed = *chosen;
        for i in 0..3 {
            executed[i] = (chosen[i] + self.perturb_share * self.offset[i])
                .clamp(-self.config.max_speed, self.config.max_speed);
        }
        executed
    }

    /// Times the expert lost its grasp and started over.
    pub fn retries(&self) -> u32 {
        self.retries
    }

    /// The next action, from the observation and the environment's
    /// privileged state (which object, where the basket is).
    pub fn act(&mut self, env: &Env, obs: &Observation) -> [f64; 7] {
        let task = env.task();
        let spec = task.object();
        let object = obs.objects[task.target];
        let (grasp_z, symmetry) = spec.grasp();
        // Grasp height relative to the object's origin, so a tilted or
        // sunk object is still grasped where it is.
        let grasp_dz = grasp_z - spec.rest_height();
        let ee = obs.ee_pos;
        let ee_yaw = yaw_of(obs.ee_quat);
        let object_yaw = yaw_of(object.quat);
        let yaw_err = match symmetry {
            Some(period) => wrap(object_yaw - ee_yaw, period),
            None => 0.0,
        };
        let [bx, by] = env.basket_xy();
        let c = self.config.clone();
        let tol = Tolerances::of(&c);
        let in_motion = c.switches == Switches::InMotion;

        let phase_before = self.phase;
        let (goal, grip, goal_yaw_err) = match self.phase {
            Phase::Approach => {
                let goal = [
                    object.pos[0],
                    object.pos[1],
                    object.pos[2] + grasp_dz + c.approach_height,
                ];
                // The yaw may be that much further off too: the descent
                // goes on turning the fingers to the object.
                let yaw_tolerance = 0.05 * tol.approach / APPROACH_TOLERANCE;
                if dist(ee, goal) < tol.approach && yaw_err.abs() < yaw_tolerance {
                    self.phase = Phase::Descend { steps: 0 };
                    // Passing through: the descent starts from this very
                    // observation (the suite's expert takes one more step
                    // towards the point above, as its datasets record).
                    if tol.pass_through {
                        return self.act(env, obs);
                    }
                }
                (goal, -1.0, yaw_err)
            }
            Phase::Descend { steps } => {
                let goal = [
                    object.pos[0],
                    object.pos[1],
                    (object.pos[2] + grasp_dz).max(0.012),
                ];
                let close = dist(ee, goal) < tol.grasp || steps >= DESCEND_STEPS;
                self.phase = if close {
                    Phase::Close {
                        steps: 0,
                        at: goal,
                        fingers: obs.fingers,
                    }
                } else {
                    Phase::Descend { steps: steps + 1 }
                };
                if close && in_motion {
                    // The fingers start closing at this very observation,
                    // and the gripper goes on to the grasp point.
                    return self.act(env, obs);
                }
                (goal, -1.0, yaw_err)
            }
            Phase::Close { steps, at, fingers } => {
                let settled = steps >= 1
                    && (0..2).all(|i| (obs.fingers[i] - fingers[i]).abs() < SETTLED)
                    && holding(obs, task.target);
                // In motion, the grasp never waits either: the fingers'
                // stop on the object is the switch.
                let settles = c.grasp == GraspRule::Settle || in_motion;
                let lift = (settles && settled) || steps + 1 >= GRIP_STEPS;
                self.phase = if lift {
                    Phase::Lift
                } else {
                    Phase::Close {
                        steps: steps + 1,
                        at,
                        fingers: obs.fingers,
                    }
                };
                if lift && settles {
                    // The lift starts from this very observation.
                    tracing::debug!(fingers = ?obs.fingers, step = env.step_index(), "expert settled");
                    return self.act(env, obs);
                }
                (at, 1.0, 0.0)
            }
            Phase::Lift => {
                let goal = [ee[0], ee[1], c.carry_height];
                if !holding(obs, task.target) {
                    self.retry();
                } else if ee[2] > c.carry_height - 0.02 {
                    self.phase = Phase::Transport;
                    if in_motion {
                        return self.act(env, obs);
                    }
                }
                (goal, 1.0, 0.0)
            }
            Phase::Transport => {
                let goal = [bx, by, c.carry_height];
                if !holding(obs, task.target) {
                    self.retry();
                } else if dist(ee, goal) < tol.basket {
                    self.phase = Phase::Lower;
                    if in_motion {
                        return self.act(env, obs);
                    }
                }
                (goal, 1.0, 0.0)
            }
            Phase::Lower => {
                // Let go with the object's bottom 2 cm above the basket floor.
                let bottom_below_ee = grasp_z;
                let goal = [bx, by, BASKET_FLOOR + bottom_below_ee + 0.02];
                if dist(ee, goal) < tol.release {
                    self.phase = Phase::Release { steps: 0, at: goal };
                    if in_motion {
                        return self.act(env, obs);
                    }
                }
                (goal, 1.0, 0.0)
            }
            Phase::Release { steps, at } => {
                self.phase = Phase::Release {
                    steps: steps + 1,
                    at,
                };
                let goal = if steps < GRIP_STEPS {
                    at
                } else {
                    [bx, by, c.carry_height]
                };
                (goal, -1.0, 0.0)
            }
        };

        if self.phase != phase_before {
            tracing::debug!(
                from = ?phase_before, to = ?self.phase, ee = ?ee, object = ?object.pos,
                fingers = ?obs.fingers, step = env.step_index(), "expert phase"
            );
        }
        // Noise in free motion only: near the object and the basket a
        // demonstrator is careful.
        let noise = match phase_before {
            Phase::Approach | Phase::Lift | Phase::Transport => c.noise,
            _ => 0.0,
        };
        self.perturb_share = match phase_before {
            // Not the lift: a fresh grasp slips under a sideways jerk. And
            // none left at the waypoint's tolerance, where the next phase
            // starts.
            Phase::Approach => fade(dist(ee, goal) - tol.approach),
            Phase::Transport => fade(dist(ee, goal) - tol.basket),
            Phase::Lower => fade(dist(ee, goal) - tol.release),
            _ => 0.0,
        };
        let mut action = [0.0; 7];
        for i in 0..3 {
            let a = (goal[i] - ee[i]) / POS_SCALE + noise * self.rng.normal();
            action[i] = a.clamp(-c.max_speed, c.max_speed);
        }
        // Orientation: fingers down, at the goal yaw. The correction of any
        // tilt (which the rotation noise causes) keeps all three rotation
        // actions alive, as in human teleoperation data.
        let target = quat_from_yaw(ee_yaw + goal_yaw_err);
        let error = rotvec_of(quat_mul(target, quat_conj(obs.ee_quat)));
        for i in 0..3 {
            action[3 + i] =
                (error[i] / ROT_SCALE + c.rot_noise * self.rng.normal()).clamp(-1.0, 1.0);
        }
        action[6] = grip;
        action
    }

    fn retry(&mut self) {
        self.retries += 1;
        self.phase = Phase::Approach;
    }
}

/// Whether the object is between the (closed) fingers.
fn holding(obs: &Observation, slot: usize) -> bool {
    let o = obs.objects[slot].pos;
    let closed = obs.fingers.iter().all(|&f| f < FINGER_OPEN - 0.005);
    let near = ((o[0] - obs.ee_pos[0]).powi(2) + (o[1] - obs.ee_pos[1]).powi(2)).sqrt() < 0.04;
    closed && near
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
