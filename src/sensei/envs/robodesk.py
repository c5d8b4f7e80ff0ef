"""Robodesk (Kannan et al. 2021) under the sensei env contract, as the paper set it up.

Ids: ``robodesk:<task>`` for any of :data:`TASKS` (the env reward is that task's sparse
success, 0 or 1 per step) and ``robodesk:desk`` (task reward always 0, for task-free
exploration). Every task's sparse reward is in ``info["task_rewards"]`` either way, so one
explored run can be finetuned on any of them (``run.task``).

Simulation
    The PyPI ``robodesk`` package's MuJoCo model, inverse kinematics and reward functions,
    driven by this module: 5-dim continuous actions in [-1, 1] (end-effector x/y/z, wrist,
    gripper), each held for ``action_repeat`` = 2 control steps of 10 physics steps (the
    paper), 250 agent steps an episode (``max_steps``; 500 control steps, as the authors'
    configs). Resets draw the package's randomisation (drawer, slide, object and arm
    positions) from the env's ``np_random``, so a seed gives the same episode. The package's
    own ``step``/``reset`` are not used: they render its top-down view at every step.

Cameras and frames
    Two free cameras look at the desk from the sides (:data:`CAMERAS`): ``right`` (the
    paper's side view, the agent's camera) and ``left`` (the second view for two-view
    annotation). ``info["frames"]`` holds each camera named in ``views`` (default both)
    rendered natively at ``frame_size`` (default 224, the paper's annotation size); the
    agent ``image`` is the ``agent_view`` frame box-filtered to 64x64. ``info["state"]`` is
    the physics state (qpos and qvel, float64 (73,)); :meth:`RobodeskEnv.render_state`
    re-renders a stored state from any camera at any size.

Rendering speed
    ``quality="fast"`` (default) turns off shadows, reflections and multisampling and sizes
    the offscreen buffer to the frames; ``quality="original"`` keeps the package's look
    (4096 px shadow maps, reflections, 4x MSAA) and is several times slower in software GL.
    Rendering runs headless through EGL (``MUJOCO_GL=egl``, set unless you set it; use
    ``MUJOCO_GL=osmesa`` with ``libosmesa6`` where EGL is missing).

Interactions (``info["interactions"]``, per object, the paper's metric)
    ``drawer``, ``slide``, ``red_button``, ``green_button``, ``blue_button``: the joint
    moves faster than 0.02 (units/s) at some physics step of the agent step; ``ball``,
    ``upright_block``, ``flat_block``: any of its x/y/z speeds exceeds 0.02 at some physics
    step. (The paper: "the joint position changes more than 0.02" for the joints; a button's
    whole travel is 0.005, so the threshold applies to the joint's speed.)

Tasks (``info["task_rewards"]``, 1.0 while the task's success condition holds)
    The package's 18 sparse tasks plus the paper's ``open_drawer_medium`` (drawer joint below
    -0.15; ``open_drawer`` needs -0.2) and ``open_drawer_light`` (below -0.12, just past the
    deepest random start at -0.10). The package compares objects with their start positions
    through live views of the simulation, so its "the other blocks did not move" conditions
    always hold; the paper's numbers include that, and so do these tasks.

Oracle of interestingness (paper, Suppl. "Oracle for Interestingness")
    Five conditions, each a 0/1 feature in ``info["oracle"]``: ``in_motion`` (an object
    moves; the ball counts only with the end effector within :data:`NEAR_BALL` of it, as it
    rolls without friction), ``drawer_open`` (past the ``open_drawer_light`` threshold),
    ``near_handle`` (the drawer or slide is still but the end effector is within
    :data:`NEAR_HANDLE` of its handle), ``near_block`` (a block is still but the end effector
    is within :data:`NEAR_BLOCK` of it), ``stacked`` (the stack task is solved).
    ``oracle_score`` is how many hold (0..5); the paper's "interesting" is a score above 0.
    ``info["oracle"]`` also holds the drawer and slide positions and the end effector's
    distances to the handles, blocks and ball.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Literal

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import robodesk  # noqa: E402

from sensei.envs.base import AGENT_RES, ContractEnv, contract_info, resize  # noqa: E402
from sensei.errors import EnvError, did_you_mean  # noqa: E402

PACKAGE_TASKS: tuple[str, ...] = (
    "open_slide", "open_drawer", "push_green", "stack", "upright_block_off_table",
    "flat_block_in_bin", "flat_block_in_shelf", "lift_upright_block", "lift_ball", "push_blue",
    "push_red", "flat_block_off_table", "ball_off_table", "upright_block_in_bin", "ball_in_bin",
    "upright_block_in_shelf", "ball_in_shelf", "lift_flat_block",
)
#: Drawer joint thresholds of the paper's easier drawer tasks (the joint runs 0 .. -0.48).
DRAWER_TASKS: dict[str, float] = {"open_drawer_medium": -0.15, "open_drawer_light": -0.12}
TASKS: tuple[str, ...] = PACKAGE_TASKS + tuple(DRAWER_TASKS)
NAMES: tuple[str, ...] = ("desk", *TASKS)

JOINT_OBJECTS: tuple[str, ...] = ("drawer", "slide", "red_button", "green_button", "blue_button")
FREE_OBJECTS: tuple[str, ...] = ("ball", "upright_block", "flat_block")
INTERACTIONS: tuple[str, ...] = JOINT_OBJECTS + FREE_OBJECTS
_JOINT_NAMES = {"drawer": "drawer_joint", "slide": "slide_joint", "red_button": "red_button",
                "green_button": "green_button", "blue_button": "blue_button"}
MOTION_THRESHOLD = 0.02  # speed above which an object counts as interacted with (paper)
NEAR_HANDLE = 0.05  # end effector to the drawer / slide handle (m)
NEAR_BLOCK = 0.08  # end effector to a block's centre (the blocks are 0.16 x 0.07 x 0.03 and 0.05 x 0.05 x 0.18 m)
NEAR_BALL = 0.10  # end effector to the ball's centre (ball radius 0.04 m)
PHYSICS_STEPS = 10  # physics steps per control step (the package's)
ORACLE_CONDITIONS: tuple[str, ...] = ("in_motion", "drawer_open", "near_handle", "near_block", "stacked")


@dataclass(frozen=True)
class Camera:
    """A free MuJoCo camera looking at ``lookat`` from ``distance`` at ``azimuth``/``elevation`` (degrees)."""

    distance: float
    azimuth: float
    elevation: float
    lookat: tuple[float, float, float]

    def mjv(self) -> mujoco.MjvCamera:
        """This camera as MuJoCo's ``MjvCamera``."""
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.distance, cam.azimuth, cam.elevation = self.distance, self.azimuth, self.elevation
        cam.lookat[:] = self.lookat
        return cam


#: ``right``: from the robot's right (+x) side, the agent's view; ``left``: the mirror view.
CAMERAS: dict[str, Camera] = {
    "right": Camera(1.7, 150.0, -35.0, (0.0, 0.45, 0.9)),
    "left": Camera(1.7, 30.0, -35.0, (0.0, 0.45, 0.9)),
}


def make(name: str, max_steps: int | None = None, **kwargs: Any) -> RobodeskEnv:
    """Build ``robodesk:<name>``; ``kwargs`` go to :class:`RobodeskEnv` (``views``, ``quality``, ...)."""
    if name not in NAMES:
        raise EnvError(f"unknown Robodesk task {name!r}{did_you_mean(name, NAMES, 0.0, 'robodesk:')} "
                       f"(known: {', '.join(NAMES)})")
    return RobodeskEnv(task=None if name == "desk" else name,
                       max_steps=250 if max_steps is None else max_steps, **kwargs)


class RobodeskEnv(ContractEnv):
    """The Robodesk desk with a Franka arm: two side cameras, interaction flags, sparse tasks, oracle."""

    interaction_names = INTERACTIONS
    task_names = TASKS

    def __init__(self, task: str | None = None, max_steps: int = 250, action_repeat: int = 2,
                 views: tuple[str, ...] | list[str] = ("right", "left"), agent_view: str = "right",
                 frame_size: int = 224, quality: Literal["fast", "original"] = "fast"):
        unknown = [v for v in (*views, agent_view) if v not in CAMERAS]
        if unknown:
            raise EnvError(f"unknown Robodesk camera {unknown[0]!r} (known: {', '.join(CAMERAS)})")
        if quality not in ("fast", "original"):
            raise EnvError(f"quality must be 'fast' or 'original', got {quality!r}")
        if max_steps < 1 or action_repeat < 1 or frame_size < AGENT_RES:
            raise EnvError(f"need max_steps >= 1, action_repeat >= 1 and frame_size >= {AGENT_RES}; "
                           f"got {max_steps}, {action_repeat}, {frame_size}")
        self.task, self.max_steps, self.action_repeat = task, int(max_steps), int(action_repeat)
        self.frame_names = tuple(views)
        self.agent_view, self.frame_size = agent_view, int(frame_size)
        #: The package's env: its physics, inverse kinematics and reward functions.
        self.desk = robodesk.RoboDesk(task=task or "open_drawer", reward="sparse")
        self.physics = self.desk.physics
        model = self.physics.model
        if quality == "fast":
            model.light_castshadow[:] = 0
            model.mat_reflectance[:] = 0
            model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth if quality == "original" else 0,
                                         self.frame_size)
        model.vis.global_.offheight = max(model.vis.global_.offheight if quality == "original" else 0,
                                          self.frame_size)
        self._scratch = self.physics.copy(share_model=True)  # for render_state
        self._renderers: dict[int, mujoco.Renderer] = {}
        named = model.name2id
        self._joint_dofs = np.array([model.jnt_dofadr[named(_JOINT_NAMES[o], "joint")] for o in JOINT_OBJECTS])
        self._free_dofs = np.array([model.jnt_dofadr[named(o, "joint")] + np.arange(3) for o in FREE_OBJECTS])
        self.action_space = gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (AGENT_RES, AGENT_RES, 3), np.uint8),
        })
        self._steps = 0
        self._frames: dict[str, np.ndarray] = {}

    # -- gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng, desk, physics = self.np_random, self.desk, self.physics
        desk.success, desk.num_steps = False, 0
        physics.reset()
        qpos = physics.named.data.qpos
        # The package's randomisation, drawn from this env's RNG.
        qpos["drawer_joint"] -= 0.10 * rng.random()
        qpos["slide_joint"] += 0.20 * rng.random()
        qpos["flat_block"][0] += 0.3 * rng.random()
        qpos["flat_block"][1] += 0.07 * rng.random()
        qpos["ball"][0] += 0.48 * rng.random()
        qpos["ball"][1] += 0.08 * rng.random()
        qpos["upright_block"][0] += 0.3 * rng.random() + 0.05
        qpos["upright_block"][1] += 0.05 * rng.random()
        ctrl_range = physics.model.actuator_ctrlrange[:desk.num_joints]
        arm = np.array([-0.30, -0.4, 0.28, -2.5, 0.13, 1.87, 0.91, 0.01, 0.01])
        physics.data.qpos[:desk.num_joints] = arm + 0.15 * rng.uniform(ctrl_range[:, 0], ctrl_range[:, 1])
        physics.data.qvel[:desk.num_joints] = 0.0
        physics.forward()
        desk.physics_copy.data.qpos[:] = physics.data.qpos[:]
        for body in FREE_OBJECTS:  # live views, as the package keeps them (module docstring)
            desk.original_pos[body] = physics.named.data.xpos[body]
        self._steps = 0
        moving = dict.fromkeys(INTERACTIONS, False)
        return self._observe(moving)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(5), -1.0, 1.0)
        physics, data = self.physics, self.physics.data
        joint_speed = np.zeros(len(JOINT_OBJECTS))
        free_speed = np.zeros(len(FREE_OBJECTS))
        for _ in range(self.action_repeat):
            target = self.desk._convert_action(action)
            for _ in range(PHYSICS_STEPS):
                data.ctrl[0:9] = target[0:9]
                data.qfrc_applied[0:9] = data.qfrc_bias[0:9]  # gravity compensation, as the package
                physics.step()
                qvel = data.qvel
                np.maximum(joint_speed, np.abs(qvel[self._joint_dofs]), out=joint_speed)
                np.maximum(free_speed, np.abs(qvel[self._free_dofs]).max(axis=1), out=free_speed)
            self.desk.physics_copy.data.qpos[:] = data.qpos[:]
        self._steps += 1
        moving = {name: bool(speed > MOTION_THRESHOLD)
                  for name, speed in zip(INTERACTIONS, np.concatenate([joint_speed, free_speed]))}
        obs, info = self._observe(moving)
        reward = info["task_rewards"][self.task] if self.task else 0.0
        return obs, reward, False, self._steps >= self.max_steps, info

    def render(self) -> np.ndarray:
        """The agent camera's annotation frame at ``frame_size``."""
        if self.agent_view in self._frames:
            return self._frames[self.agent_view]
        return self._render(self.physics, self.agent_view, self.frame_size)

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        super().close()

    # -- state

    def physics_state(self) -> np.ndarray:
        """The physics state (qpos, qvel): float64 ``(73,)``, as in ``info["state"]``."""
        return np.asarray(self.physics.get_state(), dtype=np.float64).copy()

    def render_state(self, state: np.ndarray, view: str = "right", size: int | None = None) -> np.ndarray:
        """Re-render a stored physics state from camera ``view`` at ``size`` px (default ``frame_size``)."""
        if view not in CAMERAS:
            raise EnvError(f"unknown Robodesk camera {view!r} (known: {', '.join(CAMERAS)})")
        self._scratch.set_state(np.asarray(state, dtype=np.float64))
        self._scratch.forward()
        return self._render(self._scratch, view, size or self.frame_size)

    def task_success(self) -> dict[str, float]:
        """Every task's sparse success in the current state (1.0 or 0.0)."""
        drawer = float(self.physics.named.data.qpos["drawer_joint"][0])
        success = {task: float(self.desk._get_task_reward(task, "success")) for task in PACKAGE_TASKS}
        success.update({task: float(drawer < limit) for task, limit in DRAWER_TASKS.items()})
        return success

    def _render(self, physics, view: str, size: int) -> np.ndarray:
        if size > physics.model.vis.global_.offwidth:
            raise EnvError(f"cannot render {size} px with an offscreen buffer of "
                           f"{physics.model.vis.global_.offwidth}: build the env with frame_size >= {size}")
        renderer = self._renderers.get(size)
        if renderer is None:
            try:
                renderer = self._renderers[size] = mujoco.Renderer(physics.model.ptr, size, size)
            except Exception as err:  # noqa: BLE001 - GL setup fails in many ways; all need the same fix
                raise EnvError(f"MuJoCo cannot render with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                               f"({err}); use MUJOCO_GL=egl, or MUJOCO_GL=osmesa with libosmesa6 "
                               f"installed") from err
        renderer.update_scene(physics.data.ptr, camera=CAMERAS[view].mjv())
        return renderer.render()

    def _oracle(self, moving: dict[str, bool], success: dict[str, float]) -> dict[str, float]:
        named = self.physics.named.data
        ee = named.site_xpos["end_effector"]
        dist = {
            "drawer_handle": float(np.linalg.norm(ee - named.geom_xpos["drawer_handle"])),
            "slide_handle": float(np.linalg.norm(ee - named.site_xpos["slide_handle"])),
            **{body: float(np.linalg.norm(ee - named.xpos[body])) for body in FREE_OBJECTS},
        }
        drawer_pos = float(named.qpos["drawer_joint"][0])
        in_motion = (any(moving[o] for o in (*JOINT_OBJECTS, "upright_block", "flat_block"))
                     or (moving["ball"] and dist["ball"] < NEAR_BALL))
        near_handle = ((not moving["drawer"] and dist["drawer_handle"] < NEAR_HANDLE)
                       or (not moving["slide"] and dist["slide_handle"] < NEAR_HANDLE))
        near_block = any(not moving[b] and dist[b] < NEAR_BLOCK for b in ("upright_block", "flat_block"))
        oracle = {
            "in_motion": float(in_motion),
            "drawer_open": float(drawer_pos < DRAWER_TASKS["open_drawer_light"]),
            "near_handle": float(near_handle),
            "near_block": float(near_block),
            "stacked": success["stack"],
            "drawer_pos": drawer_pos,
            "slide_pos": float(named.qpos["slide_joint"][0]),
        }
        oracle.update({f"ee_to_{name}": value for name, value in dist.items()})
        return oracle

    def _observe(self, moving: dict[str, bool]) -> tuple[dict, dict]:
        self._frames = {view: self._render(self.physics, view, self.frame_size) for view in self.frame_names}
        agent_frame = self.render()
        success = self.task_success()
        oracle = self._oracle(moving, success)
        info = contract_info(moving, oracle, oracle_score(oracle), dict(self._frames), success)
        info["state"] = self.physics_state()
        return {"image": resize(agent_frame, AGENT_RES)}, info


def oracle_score(oracle: dict[str, float]) -> float:
    """The paper's Robodesk oracle: how many of its five conditions hold (module docstring)."""
    return float(sum(oracle[name] for name in ORACLE_CONDITIONS))
