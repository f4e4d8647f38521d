//! A scripted expert for LIBERO's pick-and-place goals (`In object region`,
//! LIBERO-Object's one atom): it reads the simulator's state, not images,
//! and writes LIBERO's 7-D action, so its episodes are demonstrations in the
//! action space a policy learns. It hovers over the object with the hand
//! turned so the fingers close across the object's narrower side, descends,
//! closes, lifts over the region's container, lowers and lets go.
//!
//! Each object's size comes from its collision geoms' bounding boxes in the
//! compiled model, measured at the start of the episode in the object's own
//! frame; nothing is tabulated per object.

use crate::env::Env;
use crate::osc::{Mat3, OUTPUT_MAX};
use crate::predicates::Atom;

/// Settings of the expert; the defaults are what the tests and the suite
/// check use.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertConfig {
    /// Height of the hover pose above the object's top, metres.
    pub hover: f64,
    /// How deep below the object's top the grip site closes, metres (at
    /// most to the object's middle).
    pub grip_depth: f64,
    /// Clearance of the held object's bottom above the container's rim
    /// while carrying, metres.
    pub carry_clearance: f64,
    /// Clearance of the held object's bottom above the rim on release.
    pub release_clearance: f64,
    /// Position tolerance that ends a move, metres.
    pub tolerance: f64,
    /// Actions the gripper is given to close, and to open.
    pub close_steps: u32,
    pub open_steps: u32,
    /// Proportional gain from position error to action (1.0: the whole error
    /// in one action, at most [`OUTPUT_MAX`]).
    pub gain: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            hover: 0.08,
            grip_depth: 0.03,
            carry_clearance: 0.06,
            release_clearance: 0.02,
            tolerance: 0.01,
            close_steps: 10,
            open_steps: 8,
            gain: 1.0,
        }
    }
}

/// Where the expert is in its script.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Hover,
    Descend,
    Close,
    Lift,
    Carry,
    Lower,
    Release,
    Retreat,
}

/// Why the expert cannot act on a task.
#[derive(Debug, thiserror::Error)]
pub enum ExpertError {
    #[error("{task}: the expert moves objects into regions, and the goal has no `In` atom")]
    NoInRegionGoal { task: String },
}

/// An axis-aligned box in some frame: centre and half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extent {
    pub center: [f64; 3],
    pub half: [f64; 3],
}

/// The expert for one episode.
#[derive(Debug, Clone)]
pub struct Expert {
    config: ExpertConfig,
    phase: Phase,
    /// Actions spent in the current phase.
    in_phase: u32,
    /// The scene object moved and the region's site.
    object: usize,
    region_site: usize,
    /// The object's collision box in its own body frame.
    object_box: Extent,
    /// The container's top in the world, measured at the start.
    container_top: f64,
    /// Where the grasp closed: the grip site's height above the object's
    /// bottom, which the carry keeps.
    grip_above_bottom: f64,
    hold_xy: [f64; 2],
    /// The hand's orientation and the grasp point.
    grasp: Grasp,
    hand: Hand,
    replans: u32,
    /// The lowest the grip site came in this descent.
    lowest: f64,
}

/// Actions without 2 mm of progress that end a descent as blocked.
const STALL_ACTIONS: u32 = 6;
/// How much the other objects' boxes are grown for the first plan, metres:
/// the hand drifts by up to a centimetre on its way down.
const PLAN_MARGIN: f64 = 0.015;
/// How much a blocked descent grows the other objects' boxes for the next
/// plan, metres; after [`MAX_REPLANS`] the expert closes where it is.
const REPLAN_MARGIN: f64 = 0.01;
const MAX_REPLANS: u32 = 3;

impl Expert {
    /// The expert for the episode `env` has just been reset to.
    pub fn new(env: &Env, config: ExpertConfig) -> Result<Self, ExpertError> {
        let task = env.task();
        let (object, region) = task
            .goal
            .atoms()
            .iter()
            .find_map(|a| match *a {
                Atom::InRegion { object, region } => Some((object, region)),
                _ => None,
            })
            .ok_or_else(|| ExpertError::NoInRegionGoal {
                task: task.name.clone(),
            })?;
        let object = task
            .ids
            .object_body
            .iter()
            .position(|&b| b == object.0)
            .unwrap_or(task.target);
        let container = region.parent.map(|p| p.0);
        let object_box = body_frame_box(env, task.ids.object_body[object]);
        let container_top = match container {
            Some(body) => world_box(env, body).map_or(0.0, |b| b.center[2] + b.half[2]),
            None => env.data().site_xpos()[region.site.0][2],
        };
        let start_ori = env.ee_mat();
        let [f0, f1] = task.ids.finger_body.map(|b| env.data().xpos()[b]);
        let world_axis = normalize(sub(f1, f0));
        // In the grip site's frame: R^T v.
        let closing_axis = mat_vec(&transpose(&start_ori), world_axis);
        let site_frame = transpose(&start_ori);
        let ee = env.ee_pos();
        let hand_boxes: Vec<Extent> = task
            .ids
            .gripper_bodies
            .iter()
            .filter_map(|&b| bounding_body(env, b, |p| mat_vec(&site_frame, sub(p, ee))))
            .collect();
        let mut expert = Self {
            config,
            phase: Phase::Hover,
            in_phase: 0,
            object,
            region_site: region.site.0,
            object_box,
            container_top,
            grip_above_bottom: 0.0,
            hold_xy: [0.0; 2],
            grasp: Grasp {
                ori: start_ori,
                point: object_box.center,
            },
            hand: Hand {
                start: start_ori,
                closing_axis,
                boxes: hand_boxes,
            },
            replans: 0,
            lowest: f64::INFINITY,
        };
        expert.grasp = expert.plan(env);
        Ok(expert)
    }

    /// The grasp for the scene as it is now, the other objects' boxes grown
    /// by [`PLAN_MARGIN`], and by [`REPLAN_MARGIN`] more for each time a
    /// descent was blocked.
    fn plan(&self, env: &Env) -> Grasp {
        let task = env.task();
        let grow = PLAN_MARGIN + REPLAN_MARGIN * f64::from(self.replans);
        let obstacles: Vec<Extent> = (0..task.ids.object_body.len())
            .filter(|&k| k != self.object)
            .filter_map(|k| world_box(env, task.ids.object_body[k]))
            .map(|o| Extent {
                center: o.center,
                half: o.half.map(|h| h + grow),
            })
            .collect();
        let (obj_pos, obj_quat) = env.object_pose(self.object);
        plan_grasp(
            &self.hand,
            (obj_pos, &quat_to_mat(obj_quat), self.object_box),
            self.config.grip_depth,
            &obstacles,
        )
    }

    /// Times the expert found its descent blocked and planned again.
    pub fn replans(&self) -> u32 {
        self.replans
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The object's box in its own frame (for reports and tests).
    pub fn object_box(&self) -> Extent {
        self.object_box
    }

    /// The next action.
    pub fn act(&mut self, env: &Env) -> [f64; 7] {
        let c = self.config.clone();
        let ee = env.ee_pos();
        let (obj_pos, obj_quat) = env.object_pose(self.object);
        let obj_mat = quat_to_mat(obj_quat);
        let b = self.object_box;
        // The object's box centre in the world, and its top and bottom
        // (upright objects: the body's z is the world's).
        let middle = add(obj_pos, mat_vec(&obj_mat, b.center));
        let half_z = vertical_half(&obj_mat, b.half);
        let (top, bottom) = (middle[2] + half_z, middle[2] - half_z);
        let grip_z = (top - c.grip_depth).max(middle[2]);
        let center = add(obj_pos, mat_vec(&obj_mat, self.grasp.point));
        let site = env.data().site_xpos()[self.region_site];
        let carry_z = self.container_top + c.carry_clearance + self.grip_above_bottom;
        let release_z = self.container_top + c.release_clearance + self.grip_above_bottom;

        let ori = self.grasp.ori;
        let (target, grip) = match self.phase {
            Phase::Hover => ([center[0], center[1], top + c.hover], -1.0),
            Phase::Descend => ([center[0], center[1], grip_z], -1.0),
            Phase::Close => (
                [self.hold_xy[0], self.hold_xy[1], ee[2].max(grip_z - 0.01)],
                1.0,
            ),
            Phase::Lift => ([self.hold_xy[0], self.hold_xy[1], carry_z], 1.0),
            Phase::Carry => ([site[0], site[1], carry_z], 1.0),
            Phase::Lower => ([site[0], site[1], release_z], 1.0),
            Phase::Release => ([ee[0], ee[1], ee[2]], -1.0),
            Phase::Retreat => ([ee[0], ee[1], carry_z + 0.05], -1.0),
        };
        let error = sub(target, ee);
        let reached = norm(error) < c.tolerance;
        let horizontal = norm([error[0], error[1], 0.0]);
        self.in_phase += 1;
        let next = match self.phase {
            Phase::Hover if reached && rotation_error(&ori, &env.ee_mat()) < 0.05 => {
                Some(Phase::Descend)
            }
            Phase::Descend if error[2].abs() < 0.005 && horizontal < c.tolerance => {
                Some(Phase::Close)
            }
            Phase::Descend if ee[2] < self.lowest - 0.002 => {
                self.lowest = ee[2];
                self.in_phase = 0;
                None
            }
            Phase::Descend if self.in_phase > STALL_ACTIONS && error[2] < -0.01 => {
                if self.replans < MAX_REPLANS {
                    self.replans += 1;
                    self.grasp = self.plan(env);
                    Some(Phase::Hover)
                } else {
                    Some(Phase::Close)
                }
            }
            Phase::Descend if self.in_phase > STALL_ACTIONS => Some(Phase::Close),
            Phase::Close if self.in_phase >= c.close_steps => {
                self.grip_above_bottom = ee[2] - bottom;
                Some(Phase::Lift)
            }
            Phase::Lift if error[2].abs() < 0.02 => Some(Phase::Carry),
            Phase::Carry if horizontal < c.tolerance => Some(Phase::Lower),
            Phase::Lower if error[2].abs() < 0.01 => Some(Phase::Release),
            Phase::Release if self.in_phase >= c.open_steps => Some(Phase::Retreat),
            _ => None,
        };
        if let Some(next) = next {
            if next == Phase::Close {
                self.hold_xy = [ee[0], ee[1]];
            }
            self.lowest = f64::INFINITY;
            self.phase = next;
            self.in_phase = 0;
        }
        let mut action = [0.0; 7];
        for i in 0..3 {
            action[i] = (c.gain * error[i] / OUTPUT_MAX[i]).clamp(-1.0, 1.0);
        }
        let turn = log_rotation(&mul(&ori, &transpose(&env.ee_mat())));
        for i in 0..3 {
            action[3 + i] = (turn[i] / OUTPUT_MAX[3 + i]).clamp(-1.0, 1.0);
        }
        action[6] = grip;
        action
    }
}

/// Widest grasp the expert attempts, metres: the Panda's fingers open to
/// 8 cm, less a margin.
pub const MAX_SPAN: f64 = 0.07;
/// Turns away from the object's narrow side that the grasp may take to keep
/// the hand off its neighbours, radians (10 degree steps).
const TURNS: [f64; 7] = [
    0.0,
    DEG10,
    -DEG10,
    2.0 * DEG10,
    -2.0 * DEG10,
    3.0 * DEG10,
    -3.0 * DEG10,
];
const DEG10: f64 = std::f64::consts::PI / 18.0;
/// Shifts of the grasp point along the object's long side, metres (5 mm
/// steps, nearest first).
const SHIFTS: [f64; 13] = [
    0.0, 0.005, -0.005, 0.01, -0.01, 0.015, -0.015, 0.02, -0.02, 0.025, -0.025, 0.03, -0.03,
];
/// How much of the object's long side stays beyond a shifted grasp, metres.
const SHIFT_MARGIN: f64 = 0.01;

/// The hand at the start of the episode.
#[derive(Debug, Clone)]
struct Hand {
    start: Mat3,
    /// The fingers' closing axis in the grip site's frame.
    closing_axis: [f64; 3],
    /// Each gripper body's collision box in the grip site's frame.
    boxes: Vec<Extent>,
}

/// How the hand takes the object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// The hand's orientation, kept from the hover to the release.
    pub ori: Mat3,
    /// Where the grip site closes, horizontally, in the object's frame.
    pub point: [f64; 3],
}

/// The grasp: the start orientation turned about the world's vertical so
/// that the closing axis lies across the object's narrower horizontal side,
/// the grip point at the box's middle; or, when the hand there would reach
/// into another object's box, the nearest turn (whose span across the object
/// still fits [`MAX_SPAN`]) and shift along the long side that reaches in
/// least. The smallest change wins ties, so a clear scene gets the plain
/// grasp.
fn plan_grasp(
    hand: &Hand,
    object: ([f64; 3], &Mat3, Extent),
    grip_depth: f64,
    obstacles: &[Extent],
) -> Grasp {
    let (pos, obj, extent) = object;
    let half = extent.half;
    let plain = Grasp {
        ori: hand.start,
        point: extent.center,
    };
    // The object's body axes in the world: the columns of its matrix.
    let axis = |k: usize| [obj[0][k], obj[1][k], obj[2][k]];
    let horizontal: Vec<usize> = (0..3).filter(|&k| axis(k)[2].abs() < 0.7).collect();
    let Some(&narrow) = horizontal
        .iter()
        .min_by(|&&a, &&b| half[a].total_cmp(&half[b]))
    else {
        return plain;
    };
    let long = horizontal.iter().copied().find(|&k| k != narrow);
    let long_half = long.map_or(0.0, |k| half[k]);
    let n = axis(narrow);
    let want = n[1].atan2(n[0]);
    let have_axis = mat_vec(&hand.start, hand.closing_axis);
    let have = have_axis[1].atan2(have_axis[0]);
    let middle = add(pos, mat_vec(obj, extent.center));
    let half_z = vertical_half(obj, half);
    let grip_z = (middle[2] + half_z - grip_depth).max(middle[2]);
    let pi = std::f64::consts::PI;
    let mut best: Option<(f64, Grasp)> = None;
    for shift in SHIFTS {
        if shift != 0.0 && shift.abs() > long_half - SHIFT_MARGIN {
            continue;
        }
        let mut point = extent.center;
        if let Some(k) = long {
            point[k] += shift;
        }
        let at = add(pos, mat_vec(obj, point));
        let grip = [at[0], at[1], grip_z];
        for turn_off in TURNS {
            let span = 2.0 * (half[narrow] * turn_off.cos() + long_half * turn_off.sin().abs());
            if span > MAX_SPAN && turn_off != 0.0 {
                continue;
            }
            let mut turn = want + turn_off - have;
            // The fingers are symmetric: a half turn is the same grasp.
            while turn > pi / 2.0 {
                turn -= pi;
            }
            while turn < -pi / 2.0 {
                turn += pi;
            }
            let (s, c) = turn.sin_cos();
            let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
            let ori = mul(&rz, &hand.start);
            let overlap: f64 = hand
                .boxes
                .iter()
                .map(|b| box_overlap(&ori, *b, grip, obstacles))
                .sum();

            if best.as_ref().is_none_or(|(o, _)| overlap < *o - 1e-9) {
                best = Some((overlap, Grasp { ori, point }));
            }
        }
    }
    best.map_or(plain, |(_, g)| g)
}

/// How deep, summed over a grid of points of one of the hand's boxes, the
/// hand at `grip` with orientation `ori` reaches into the obstacles' boxes.
fn box_overlap(ori: &Mat3, hand: Extent, grip: [f64; 3], obstacles: &[Extent]) -> f64 {
    const GRID: [f64; 5] = [-1.0, -0.5, 0.0, 0.5, 1.0];
    let mut total = 0.0;
    for u in GRID {
        for v in GRID {
            for w in GRID {
                let local = [
                    hand.center[0] + u * hand.half[0],
                    hand.center[1] + v * hand.half[1],
                    hand.center[2] + w * hand.half[2],
                ];
                let p = add(grip, mat_vec(ori, local));
                for o in obstacles {
                    let depth = (0..3)
                        .map(|i| o.half[i] - (p[i] - o.center[i]).abs())
                        .fold(f64::INFINITY, f64::min);
                    total += depth.max(0.0);
                }
            }
        }
    }
    total
}

/// Half the vertical extent of a box of half extents `half` rotated by `m`.
fn vertical_half(m: &Mat3, half: [f64; 3]) -> f64 {
    (0..3).map(|k| (m[2][k] * half[k]).abs()).sum()
}

/// The box of the collision geoms of `body`'s tree, in `body`'s frame.
fn body_frame_box(env: &Env, body: usize) -> Extent {
    let data = env.data();
    let origin = data.xpos()[body];
    let frame = transpose(&quat_to_mat(data.xquat()[body]));
    bounding(env, body, |p| mat_vec(&frame, sub(p, origin))).unwrap_or(Extent {
        center: [0.0; 3],
        half: [0.02; 3],
    })
}

/// The box of the collision geoms of `body`'s tree, in the world.
fn world_box(env: &Env, body: usize) -> Option<Extent> {
    bounding(env, body, |p| p)
}

/// The bounding box of the corners of every collision geom's own box under
/// `body`'s root, each corner mapped by `to_frame`.
fn bounding(env: &Env, body: usize, to_frame: impl Fn([f64; 3]) -> [f64; 3]) -> Option<Extent> {
    let root = env.task().model.body_rootid()[body] as usize;
    bounding_where(
        env,
        |b| env.task().model.body_rootid()[b] as usize == root,
        to_frame,
    )
}

/// As [`bounding`], of the geoms of `body` itself.
fn bounding_body(
    env: &Env,
    body: usize,
    to_frame: impl Fn([f64; 3]) -> [f64; 3],
) -> Option<Extent> {
    bounding_where(env, |b| b == body, to_frame)
}

fn bounding_where(
    env: &Env,
    include: impl Fn(usize) -> bool,
    to_frame: impl Fn([f64; 3]) -> [f64; 3],
) -> Option<Extent> {
    let model = &env.task().model;
    let data = env.data();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for g in 0..model.geom_bodyid().len() {
        let b = model.geom_bodyid()[g] as usize;
        if !include(b) || (model.geom_contype()[g] == 0 && model.geom_conaffinity()[g] == 0) {
            continue;
        }
        let aabb = model.geom_aabb()[g];
        let m = data.geom_xmat()[g];
        let gm = [[m[0], m[1], m[2]], [m[3], m[4], m[5]], [m[6], m[7], m[8]]];
        let gp = data.geom_xpos()[g];
        for corner in 0..8 {
            let local: [f64; 3] = std::array::from_fn(|i| {
                let sign = if corner >> i & 1 == 1 { 1.0 } else { -1.0 };
                aabb[i] + sign * aabb[3 + i]
            });
            let p = to_frame(add(gp, mat_vec(&gm, local)));
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
        }
    }
    lo[0].is_finite().then(|| Extent {
        center: std::array::from_fn(|i| 0.5 * (lo[i] + hi[i])),
        half: std::array::from_fn(|i| 0.5 * (hi[i] - lo[i])),
    })
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn normalize(v: [f64; 3]) -> [f64; 3] {
    let n = norm(v);
    if n > 0.0 { v.map(|x| x / n) } else { v }
}

fn mat_vec(m: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
}

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[k][j]).sum()))
}

fn transpose(a: &Mat3) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]))
}

/// A unit quaternion (w x y z) as a rotation matrix.
fn quat_to_mat(q: [f64; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// The rotation vector (axis times angle) of a rotation matrix.
fn log_rotation(r: &Mat3) -> [f64; 3] {
    let cos = ((r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
    let angle = cos.acos();
    let v = [r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]];
    let s = angle.sin();
    if s.abs() < 1e-9 {
        // No turn, or a half turn (which the expert never asks for).
        return [0.0; 3];
    }
    v.map(|x| x * angle / (2.0 * s))
}

/// The angle between two orientations.
fn rotation_error(a: &Mat3, b: &Mat3) -> f64 {
    norm(log_rotation(&mul(a, &transpose(b))))
}
