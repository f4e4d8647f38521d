//! The MJCF of the suite: one model holds the table, the basket, the gripper
//! and all ten objects. A task places its six objects on the table and parks
//! the other four on the floor, out of reach, so every task shares one
//! compiled model; each task steps a variant of it in which the parked four
//! collide with nothing (`SuiteModel::task_model`). Bodies at rest sleep.

use std::fmt::Write as _;

use super::objects::{Family, OBJECTS, ObjectSpec};

/// Physics step, seconds. 25 steps make one 20 Hz control step.
pub const TIMESTEP: f64 = 0.002;
/// Control period, seconds (20 Hz, as LIBERO).
pub const CONTROL_DT: f64 = 0.05;
/// Maximum opening of each finger from the centre line, metres (9 cm between
/// the pads: the widest object is 6 cm).
pub const FINGER_OPEN: f64 = 0.045;
/// Basket inner half extents (x, y) and wall height, metres.
pub const BASKET_INNER: [f64; 2] = [0.09, 0.07];
pub const BASKET_WALL_HEIGHT: f64 = 0.07;
/// Basket floor thickness: the floor's top is this high above the table.
pub const BASKET_FLOOR: f64 = 0.008;
/// Height of the floor on which absent objects are parked.
pub const FLOOR_Z: f64 = -0.8;
/// Offscreen render size (the images of the observation).
pub const IMAGE_SIZE: usize = 128;

pub fn body_name(object: &ObjectSpec) -> String {
    format!("obj_{}", object.name)
}

/// Where an absent object waits, on the floor beside the table.
pub fn parking_spot(slot: usize) -> [f64; 3] {
    [
        0.8 + 0.15 * slot as f64,
        0.8,
        FLOOR_Z + OBJECTS[slot].rest_height(),
    ]
}

fn rgba(c: [f32; 4]) -> String {
    format!("{} {} {} {}", c[0], c[1], c[2], c[3])
}

fn object_geoms(o: &ObjectSpec, out: &mut String) {
    let [ex, ey, ez] = o.extents;
    let c = rgba(o.rgba);
    // `write!` into a String cannot fail.
    let _ = match o.family {
        Family::Can => writeln!(
            out,
            r#"      <geom class="object" type="cylinder" size="{} {}" rgba="{c}"/>"#,
            ex / 2.0,
            ez / 2.0
        ),
        Family::Carton => writeln!(
            out,
            r#"      <geom class="object" type="box" size="{} {} {}" rgba="{c}"/>
      <geom class="object" type="box" size="{} {} 0.004" pos="0 0 {}" rgba="0.2 0.3 0.8 1"/>"#,
            ex / 2.0,
            ey / 2.0,
            ez / 2.0 - 0.004,
            ex / 2.0 - 0.002,
            ey / 2.0 - 0.002,
            ez / 2.0 - 0.004
        ),
        Family::FlatBox => writeln!(
            out,
            r#"      <geom class="object" type="box" size="{} {} {}" rgba="{c}"/>"#,
            ex / 2.0,
            ey / 2.0,
            ez / 2.0
        ),
        Family::Bottle => {
            // Wide body (lower 70%) and a neck (upper 30%).
            let body_h = 0.7 * ez;
            let neck_h = ez - body_h;
            writeln!(
                out,
                r#"      <geom class="object" type="cylinder" size="{} {}" pos="0 0 {}" rgba="{c}"/>
      <geom class="object" type="cylinder" size="0.012 {}" pos="0 0 {}" rgba="{c}"/>"#,
                ex / 2.0,
                body_h / 2.0,
                -ez / 2.0 + body_h / 2.0,
                neck_h / 2.0,
                ez / 2.0 - neck_h / 2.0
            )
        }
    };
}

/// The whole suite as MJCF text.
pub fn mjcf() -> String {
    let mut objects = String::new();
    for (slot, o) in OBJECTS.iter().enumerate() {
        let [x, y, z] = parking_spot(slot);
        let _ = writeln!(
            objects,
            r#"    <body name="{}" pos="{x} {y} {z}">
      <freejoint name="{}_joint"/>
      <inertial pos="0 0 0" mass="{}" diaginertia="{} {} {}"/>"#,
            body_name(o),
            body_name(o),
            o.mass,
            // A solid box's inertia from the bounding box: close enough for
            // contact dynamics, and the same for every member of a family.
            o.mass * (o.extents[1].powi(2) + o.extents[2].powi(2)) / 12.0,
            o.mass * (o.extents[0].powi(2) + o.extents[2].powi(2)) / 12.0,
            o.mass * (o.extents[0].powi(2) + o.extents[1].powi(2)) / 12.0,
        );
        object_geoms(o, &mut objects);
        objects.push_str("    </body>\n");
    }

    let [ix, iy] = BASKET_INNER;
    let wall = 0.004;
    let wz = BASKET_WALL_HEIGHT / 2.0;
    format!(
        r#"<mujoco model="ata-libero-object">
  <compiler angle="radian" autolimits="true"/>
  <!-- Elliptic cones with impratio 10 hold a grasp; default contacts slip.
       Sleeping: a body at rest (a distractor on the table, an absent
       object) leaves the simulation until something awake touches it,
       about three times the physics steps per second. -->
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag sleep="enable"/>
  </option>
  <size memory="4M"/>
  <visual>
    <!-- Shadows and multisampling off: 50x faster under Mesa's software renderer. -->
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{IMAGE_SIZE}" offheight="{IMAGE_SIZE}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <geom friction="1 0.005 0.0001" solref="0.005 1"/>
    <default class="object">
      <geom condim="4" friction="1.2 0.01 0.0001"/>
    </default>
    <default class="finger">
      <geom condim="4" friction="2 0.02 0.001" rgba="0.25 0.25 0.28 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 -0.4 1.5" dir="0 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" pos="0 0 {FLOOR_Z}" size="3 3 0.1" rgba="0.3 0.3 0.3 1"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.45 0.6 0.02" rgba="0.62 0.5 0.38 1"/>
    <camera name="agentview" pos="0 -0.75 0.55" xyaxes="1 0 0 0 0.6 0.8" fovy="50"/>
    <body name="basket" mocap="true" pos="{bx} {by} 0">
      <geom name="basket_floor" type="box" size="{ox} {oy} {hf}" pos="0 0 {hf}" rgba="0.55 0.4 0.2 1"/>
      <geom type="box" size="{wall} {oy} {wz}" pos="{wxp} 0 {wzc}" rgba="0.55 0.4 0.2 1"/>
      <geom type="box" size="{wall} {oy} {wz}" pos="{wxn} 0 {wzc}" rgba="0.55 0.4 0.2 1"/>
      <geom type="box" size="{ix} {wall} {wz}" pos="0 {wyp} {wzc}" rgba="0.55 0.4 0.2 1"/>
      <geom type="box" size="{ix} {wall} {wz}" pos="0 {wyn} {wzc}" rgba="0.55 0.4 0.2 1"/>
    </body>
    <body name="gripper_target" mocap="true" pos="0 0 0.3"/>
    <!-- The gripper's frame is the end-effector point, 1 cm above the
         fingertips; identity orientation points the fingers down. -->
    <body name="gripper" pos="0 0 0.3" gravcomp="1">
      <freejoint name="gripper_joint"/>
      <inertial pos="0 0 0.09" mass="0.5" diaginertia="0.002 0.002 0.002"/>
      <geom name="palm" type="box" size="0.015 0.06 0.012" pos="0 0 0.102" rgba="0.2 0.2 0.22 1"/>
      <!-- Behind the palm, looking down at the point between the fingertips. -->
      <camera name="eye_in_hand" pos="-0.05 0 0.12" xyaxes="0 -1 0 0.923 0 0.385" fovy="75"/>
      <!-- Group 4: not drawn in camera images by default. -->
      <site name="ee" size="0.004" rgba="1 0 0 1" group="4"/>
      <body name="finger_left" gravcomp="1">
        <joint name="finger_left" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" damping="8"/>
        <inertial pos="0 0.005 0.04" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>
        <geom class="finger" type="box" size="0.01 0.005 0.05" pos="0 0.005 0.04"/>
      </body>
      <body name="finger_right" gravcomp="1">
        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN}" damping="8"/>
        <inertial pos="0 -0.005 0.04" mass="0.05" diaginertia="2e-5 2e-5 2e-5"/>
        <geom class="finger" type="box" size="0.01 0.005 0.05" pos="0 -0.005 0.04"/>
      </body>
    </body>
{objects}  </worldbody>
  <contact>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <equality>
    <weld name="gripper_weld" body1="gripper_target" body2="gripper" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>
  </equality>
  <actuator>
    <position name="finger_left" joint="finger_left" kp="600" ctrlrange="0 {FINGER_OPEN}" forcerange="-25 25"/>
    <position name="finger_right" joint="finger_right" kp="600" ctrlrange="0 {FINGER_OPEN}" forcerange="-25 25"/>
  </actuator>
</mujoco>
"#,
        bx = super::suite::BASKET_XY[0],
        by = super::suite::BASKET_XY[1],
        ox = ix + 2.0 * wall,
        oy = iy + 2.0 * wall,
        hf = BASKET_FLOOR / 2.0,
        wxp = ix + wall,
        wxn = -(ix + wall),
        wyp = iy + wall,
        wyn = -(iy + wall),
        wzc = wz,
    )
}
