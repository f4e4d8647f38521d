"""robosuite 1.4.0's own OSC_POSE on its Lift task with the Panda: the
reference the controller tests in libero/tests/control.rs are read against.

Set up (a throwaway venv, outside the repository):

    python3 -m venv /tmp/rsvenv
    /tmp/rsvenv/bin/pip install mujoco==3.17.0 termcolor numba scipy pillow \
        opencv-python-headless ~/.cache/ata/downloads/robosuite-1.4.0-py3-none-any.whl
    /tmp/rsvenv/bin/python libero/bench/robosuite_osc.py

robosuite 1.4.0 predates MuJoCo 3.17.0 in two places; this script patches
the installed files (once, in place) before importing it: joint types are
compared as ints (`utils/binding_utils.py`), and `mj_fullM` takes the data,
not `qM` (`controllers/base_controller.py`).

Prints what the three tests compare with: the drift under 20 zero actions
from reset, x after each of six +1 x actions and the distance off the x
axis, and the position error every 0.05 s after one +5 cm goal is set and
kept for 1 s.
"""

import importlib.util
import pathlib

root = pathlib.Path(importlib.util.find_spec("robosuite").origin).parent
patches = {
    "utils/binding_utils.py": [
        (
            "joint_type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)",
            "int(joint_type) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))",
        ),
        ("joint_type == mujoco.mjtJoint.mjJNT_FREE", "int(joint_type) == int(mujoco.mjtJoint.mjJNT_FREE)"),
        ("joint_type == mujoco.mjtJoint.mjJNT_BALL", "int(joint_type) == int(mujoco.mjtJoint.mjJNT_BALL)"),
    ],
    "controllers/base_controller.py": [
        (
            "mujoco.mj_fullM(self.sim.model._model, mass_matrix, self.sim.data.qM)",
            "mujoco.mj_fullM(self.sim.model._model, self.sim.data._data, mass_matrix)",
        ),
    ],
}
for name, edits in patches.items():
    path = root / name
    text = path.read_text()
    for old, new in edits:
        text = text.replace(old, new)
    path.write_text(text)

import numpy as np  # noqa: E402
import robosuite as suite  # noqa: E402
from robosuite.controllers import load_controller_config  # noqa: E402


def make():
    env = suite.make(
        "Lift",
        robots=["Panda"],
        controller_configs=load_controller_config(default_controller="OSC_POSE"),
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
        ignore_done=True,
    )
    return env, env.reset()


env, obs = make()
p0 = obs["robot0_eef_pos"].copy()
worst = 0.0
for _ in range(20):
    obs, *_ = env.step(np.zeros(7))
    worst = max(worst, float(np.linalg.norm(obs["robot0_eef_pos"] - p0)))
print(f"zero action, 1 s: worst drift {worst:.3g} m")

start = obs["robot0_eef_pos"].copy()
moved = []
for _ in range(6):
    obs, *_ = env.step(np.array([1.0, 0, 0, 0, 0, 0, 0]))
    moved.append(obs["robot0_eef_pos"] - start)
print("x after each +1 action:", [round(float(m[0]), 4) for m in moved])
print(f"off the x axis: {float(np.linalg.norm(moved[-1][1:])):.4f} m")

env, _ = make()
for _ in range(10):
    env.step(np.zeros(7))
robot, c = env.robots[0], env.robots[0].controller
action = np.array([1.0, 0, 0, 0, 0, 0, 0])
robot.control(action, policy_step=True)
env.sim.step()
goal = c.goal_pos.copy()
trace = []
for k in range(1, 20 * 25):
    robot.control(action, policy_step=False)
    env.sim.step()
    if k % 25 == 24:
        env.sim.forward()
        c.update(force=True)
        trace.append(round(float(np.linalg.norm(c.ee_pos - goal)), 4))
print("+5 cm in x set once, error per 0.05 s:", trace)
