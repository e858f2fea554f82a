"""PyBullet foundation for the simulated tasks: a Franka Panda on a table, seen by a camera.

`PandaEnv` is a gymnasium `Env` that owns everything the tasks share:

* the scene: pybullet_data's Franka Panda (rendered with its low-polygon collision meshes,
  see `lowpoly_panda_urdf`) standing at the origin on pybullet_data's table, whose top is
  the plane z = 0; PyBullet DIRECT mode, one private physics client per env;
* control: end-effector position control through IK with the hand pointing down
  (optionally rolled about the vertical by `roll_target`), as the reference benchmark does
  it: an action is a displacement of the hand from where it is now (clamped to the task's
  workspace box), and the physics (240 Hz) runs until the hand is within `move_tolerance`
  of that target and the fingers have stopped, or `max_substeps` physics steps have run
  (the reference: 0.1 mm, 100; it does not wait for the fingers).
  IK is solved once per action and again every `ik_every` substeps while the hand is not
  there yet (the reference re-solves at every substep; the same motion, several times
  cheaper);
* observation: `{"rgb": uint8 (3, 84, 84), "wrench": float32 (6,)}`; the wrench is the
  reaction force (N) and torque (Nm) at the fixed flange joint `panda_joint8` (index 7),
  averaged over the physics steps of the action (a rest-to-rest move's inertial part
  averages out, contact forces during the move stay),
  minus the free-space reading of the still hand at the home pose (the hand's static
  weight, about 9.9 N), so it reads ~0 in free space and is large on contact;
* `info` every step: `contact` (hand/finger links touching any other body), `success`,
  `wrench_norm`, `ee_pos` plus the task's own diagnostics;
* episodes: `max_episode_steps` (200) actions then `truncated=True`; success ends the
  episode (`terminated=True`) with a `success_bonus` of +25; a task's `info["failed"]`
  (e.g. the object left the workspace) ends it too, without the bonus;
* real seeding: `reset(seed=s)` restores a snapshot of the freshly built scene
  (`restoreState`), then randomises the episode from `self.np_random` only, so the same
  seed gives the same frames and wrenches, step by step.

Writing a task
--------------
Subclass `PandaEnv` (one module per task in `vtt/envs/`, registered in `vtt.envs.TASKS`)::

    @dataclass
    class MyConfig(EnvConfig):          # optional: task options, settable via make(**overrides)
        tolerance: float = 0.05

    class MyEnv(PandaEnv):
        task = "my_task"
        action_dim = 3                  # actions are float32 in [-1, 1]^action_dim
        config_cls = MyConfig

        def _build_scene(self):         # once, before the snapshot: load static/persistent
            self.block = self.spawn_box((0.025,) * 3, mass=0.2, rgba=(1, 0, 0, 1),
                                        pos=(0.5, 0, 0.025))

        def _reset_task(self, rng):     # every reset, after the snapshot is restored:
            # move/resize things with rng (a numpy Generator), e.g.
            self.p.resetBasePositionAndOrientation(self.block, (x, y, 0.025), (0, 0, 0, 1))
            # bodies created here with episode=True are removed again at the next reset
            # optional: set self.gripper_target / self.roll_target; the base then puts the
            # hand at self._initial_hand_pos(rng) (override it) by IK + resetJointState.

        def _task_info(self) -> dict:   # after every reset and step; MUST contain "success"
            return {"success": ..., "block_pos": ..., "distance": ...,
                    "object_contact": ...,  # optional: hand touches the task's object
                    "failed": ...}          # optional: True ends the episode, no bonus

        def _reward(self, info) -> float:   # dense part; the base adds success_bonus
            return -info["distance"]

        def _apply_action(self, a):     # optional: default maps a[:3] to a hand move and
            self.move_hand(a[:3])       # keeps the gripper as the task set it
            self.gripper_target = ...   # finger opening per finger, metres in [0, 0.04]

        def expert_action(self) -> np.ndarray:   # scripted controller on privileged state
            ...

Helpers for subclasses: `self.p` (the BulletClient), `self.robot`, `self.table`,
`spawn_box`, `spawn_visual_box`, `ee_pos()`, `ee_orn()`, `finger_opening()`,
`hand_contact_points(body=None)`, `in_hand_contact(body=None)`, `move_hand(delta)`,
`hand_target`, `gripper_target`, `roll_target`, `step_count`, `last_wrench`, `cfg`,
`last_substeps` (physics steps the last action ran), `contact_during_action(body)`.
Constants: `HAND_LINKS`, `FINGER_LINKS`, `EE_LINK`, `TABLE_TOP_Z`, `GRIPPER_OPEN`.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import functools
import hashlib
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from vtt.faults import SensorFaults, check_fault

ARM_JOINTS = tuple(range(7))
FT_JOINT = 7  # panda_joint8: fixed flange joint between link7 and the hand
HAND_LINKS = (8, 9, 10)  # panda_hand, left finger, right finger
FINGER_LINKS = (9, 10)
FINGER_JOINTS = (9, 10)
EE_LINK = 11  # panda_grasptarget: between the fingertips, 0.105 m below the flange
TABLE_TOP_Z = 0.0
GRIPPER_OPEN = 0.04  # per-finger opening at the joint limit, metres
HOME_JOINTS = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785)
# the reference's initial arm joints (MiniTouch PandaEnv): the paper tasks' rest pose
REF_JOINTS = (-0.028, 0.853, -0.016, -1.547, 0.017, 2.4, 2.305)
JOINT_LOWER = (-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671)
JOINT_UPPER = (2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671)
JOINT_RANGE = tuple(u - lo for lo, u in zip(JOINT_LOWER, JOINT_UPPER, strict=True))


@dataclass
class EnvConfig:
    """Options shared by every sim task; every field can be overridden via `make(**kw)`.

    Defaults are the reference benchmark's (the VTT authors' MiniTouch `PandaHaptics`):
    6 cm of hand motion per step at |a| = 1 from the measured hand position, executed until
    the hand is within 0.1 mm of the target or 100 physics steps have run, 500 N m arm
    motors. Tasks set their own workspace, camera and start state.
    """

    image_size: int = 84  # square RGB observation, pixels
    time_step: float = 1.0 / 240.0  # physics step, seconds
    max_substeps: int = 100  # cap on physics steps per action (reference: 100)
    move_tolerance: float = 1e-4  # m: the action ends once the hand is this close (ref 1e-4)
    ik_every: int = 10  # re-solve IK every this many substeps while not there yet
    ik_iterations: int = 100  # max iterations of each IK solve (from the current pose)
    arm_force: float = 500.0  # max motor force of each arm joint (reference: 500)
    arm_gain: float = 0.3  # position gain of the arm's joint motors
    finger_forces: tuple[float, float] = (25.0, 20.0)  # left, right finger motor forces, N
    max_episode_steps: int = 200  # truncation
    action_scale: float = 0.06  # metres of hand motion per step at |a| = 1 (reference 0.06)
    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.005)  # hand target box, m
    workspace_high: tuple[float, float, float] = (0.80, 0.35, 0.45)
    home_pos: tuple[float, float, float] = (0.5, 0.0, 0.2)  # hand position after reset
    hand_yaw: float = -np.pi / 2  # hand about the vertical; -pi/2: fingers open along x (ref)
    success_bonus: float = 25.0
    terminate_on_success: bool = True
    contact_from_wrench: bool = False  # info["contact"] = |F| > threshold instead of sim contacts
    contact_force_threshold: float = 15.0  # N, the reference's threshold
    renderer: str = "tiny"  # "tiny" (CPU, ER_TINY_RENDERER) or "egl" (eglRenderer plugin)
    camera_eye: tuple[float, float, float] = (1.1, 0.0, 0.6)
    camera_target: tuple[float, float, float] = (0.5, 0.0, 0.18)
    # set: the view is pybullet's computeViewMatrixFromYawPitchRoll(camera_target,
    # camera_distance, yaw, pitch, roll, z up), as the reference's; camera_eye is ignored
    camera_ypr: tuple[float, float, float] | None = None  # degrees
    camera_distance: float = 0.7
    camera_fov: float = 50.0  # vertical field of view, degrees
    camera_near: float = 0.05  # near clipping plane, m
    randomize: bool = True  # False: every reset gives the task's nominal layout
    extra: dict[str, Any] = field(default_factory=dict)  # free-form task options
    # an injected sensor fault (`vtt.faults`: frozen, swapped, occluded, drift, dropout,
    # delayed, camera_offset) from step fault_start of every episode on; None: clean sensors
    fault: str | None = None
    fault_start: int = 20
    fault_level: float | None = None  # the fault's size; None: its default (vtt.faults)


def config_from_overrides(cls: type[EnvConfig], overrides: dict[str, Any]) -> EnvConfig:
    """Build `cls` from keyword overrides; unknown keys raise ValueError naming the allowed."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown env option(s) {unknown} for {cls.__name__}; allowed: {sorted(names)}"
        )
    cfg = cls(**overrides)
    if cfg.renderer not in ("tiny", "egl"):
        raise ValueError(f"renderer must be 'tiny' or 'egl', got {cfg.renderer!r}")
    if cfg.max_substeps < 1 or cfg.max_episode_steps < 1 or cfg.image_size < 8:
        raise ValueError("max_substeps >= 1, max_episode_steps >= 1 and image_size >= 8 required")
    if cfg.ik_every < 1 or cfg.move_tolerance <= 0 or cfg.action_scale <= 0:
        raise ValueError("ik_every >= 1, move_tolerance > 0 and action_scale > 0 required")
    check_fault(cfg.fault, cfg.fault_start, cfg.fault_level)
    if any(lo > hi for lo, hi in zip(cfg.workspace_low, cfg.workspace_high, strict=True)):
        raise ValueError(f"workspace_low {cfg.workspace_low} must be <= workspace_high "
                         f"{cfg.workspace_high} in every axis")
    return cfg


def lowpoly_panda_urdf() -> str:
    """Path of a copy of pybullet_data's panda.urdf whose visuals are the collision meshes.

    The collision meshes are ~20x smaller than the visual ones and make the tiny renderer
    several times faster. Mesh paths are made absolute, so the copy can live in a cache dir.
    """
    src_dir = os.path.join(pybullet_data.getDataPath(), "franka_panda")
    with open(os.path.join(src_dir, "panda.urdf")) as f:
        text = f.read()
    text = text.replace("meshes/visual/", "meshes/collision/")
    text = text.replace("package://meshes/", os.path.join(src_dir, "meshes") + "/")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    cache = os.path.join(tempfile.gettempdir(), "vtt_envs")
    os.makedirs(cache, exist_ok=True)
    path = os.path.join(cache, f"panda_lowpoly_{digest}.urdf")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)  # atomic: concurrent envs never see a half-written file
    return path


@contextlib.contextmanager
def _quiet_stdout():
    """Send C-level stdout to /dev/null for the duration (JSON-last-line commands need it)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (pytest capture etc.)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


_HAND_DOWN_EULER = (np.pi, 0.0, 0.0)  # grasptarget z axis pointing down, fingers along world y


class PandaEnv(gym.Env):
    """Base of the PyBullet tasks; see the module docstring for how to write a task."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 20}
    task: ClassVar[str] = ""
    action_dim: ClassVar[int] = 3
    config_cls: ClassVar[type[EnvConfig]] = EnvConfig
    rest_joints: ClassVar[tuple[float, ...]] = REF_JOINTS  # arm pose at build; IK rest pose

    def __init__(self, seed: int | None = None, **overrides: Any):
        self.cfg = config_from_overrides(self.config_cls, overrides)
        cfg = self.cfg
        self.max_episode_steps = cfg.max_episode_steps
        self.last_substeps = 0  # physics steps the last action (or reset) ran
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.action_dim,), np.float32)
        s = cfg.image_size
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (3, s, s), np.uint8),
                "wrench": gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
            }
        )
        self._seed = seed
        self._ws_low = np.asarray(cfg.workspace_low, np.float64)
        self._ws_high = np.asarray(cfg.workspace_high, np.float64)
        with _quiet_stdout():  # pybullet prints "argv[0]=" on connect; keep stdout clean
            self.p = BulletClient(connection_mode=pybullet.DIRECT)
        self._egl_plugin = None
        # the calls made at every physics step, bound to this client once: BulletClient's
        # per-call attribute wrapping costs ~10 us a call
        cid = self.p._client
        self._step_sim = functools.partial(pybullet.stepSimulation, physicsClientId=cid)
        self._joint_state = functools.partial(pybullet.getJointState, physicsClientId=cid)
        self._link_state = functools.partial(pybullet.getLinkState, physicsClientId=cid)
        self._contacts = functools.partial(pybullet.getContactPoints, physicsClientId=cid)
        self._faults = SensorFaults(cfg.fault, cfg.fault_start, cfg.fault_level)
        self._load_scene()
        # timing of the last step, for benchmarks (seconds)
        self.render_time = 0.0
        self.physics_time = 0.0
        self.step_count = 0
        self._needs_reset = True

    # ------------------------------------------------------------------ scene
    def _load_scene(self) -> None:
        p = self.p
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=self.cfg.time_step, deterministicOverlappingPairs=1)
        p.configureDebugVisualizer(p.COV_ENABLE_SHADOWS, 0)
        if self.cfg.renderer == "egl":
            self._load_egl()
        self.table = p.loadURDF("table/table.urdf", (0.5, 0.0, TABLE_TOP_Z - 0.625),
                                useFixedBase=True)
        # an untextured wood colour renders ~12% faster than the texture, and looks the same
        p.changeVisualShape(self.table, -1, textureUniqueId=-1, rgbaColor=(0.72, 0.58, 0.42, 1))
        flags = p.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS | p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        self.robot = p.loadURDF(lowpoly_panda_urdf(), (0, 0, TABLE_TOP_Z), useFixedBase=True,
                                flags=flags)
        p.enableJointForceTorqueSensor(self.robot, FT_JOINT, True)
        for link, rgba in ((8, (0.25, 0.25, 0.28, 1)), (9, (0.15, 0.15, 0.15, 1)),
                           (10, (0.15, 0.15, 0.15, 1))):
            p.changeVisualShape(self.robot, link, rgbaColor=rgba)
        for j in FINGER_JOINTS:
            p.changeDynamics(self.robot, j, lateralFriction=1.0, spinningFriction=0.01)
        for j, q in zip(ARM_JOINTS, self.rest_joints, strict=True):
            p.resetJointState(self.robot, j, q)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, GRIPPER_OPEN)
        self._episode_bodies: list[int] = []
        self.hand_target = np.asarray(self.cfg.home_pos, np.float64)
        self.gripper_target = GRIPPER_OPEN
        self.roll_target = 0.0
        self._build_scene()
        self._place_hand(np.asarray(self.cfg.home_pos, np.float64), GRIPPER_OPEN, 0.0)
        self._step_contact: bool | None = None
        self._touched: set[int] | None = None
        self._wrench_offset = self._calibrate_wrench()
        self._snapshot = p.saveState()
        cfg = self.cfg
        if cfg.camera_ypr is not None:
            yaw, pitch, roll = cfg.camera_ypr
            self._view = p.computeViewMatrixFromYawPitchRoll(cfg.camera_target, cfg.camera_distance,
                                                             yaw, pitch, roll, 2)
        else:
            self._view = p.computeViewMatrix(cfg.camera_eye, cfg.camera_target, (0, 0, 1))
        self._proj = p.computeProjectionMatrixFOV(cfg.camera_fov, 1.0, cfg.camera_near, 100.0)

    def _load_egl(self) -> None:
        try:
            import pkgutil

            egl = pkgutil.get_loader("eglRenderer")
            plugin = self.p.loadPlugin(egl.get_filename(), "_eglRendererPlugin") if egl else -1
        except Exception:  # noqa: BLE001 - any failure means: no EGL on this machine
            plugin = -1
        if plugin < 0:
            raise ValueError("renderer='egl' requested but the eglRenderer plugin did not load")
        self._egl_plugin = plugin

    def _calibrate_wrench(self) -> np.ndarray:
        """Free-space flange reading of the still hand at home: the static weight to remove."""
        self._command_joints(self._ik(self.hand_target, self.roll_target))
        for _ in range(24):
            self.p.stepSimulation()
        return self._raw_wrench()

    # --------------------------------------------------------------- subclass hooks
    def _build_scene(self) -> None:
        """Create the task's bodies once (before the snapshot). Default: nothing."""

    def _reset_task(self, rng: np.random.Generator) -> None:
        """Randomise the episode with `rng` only. Default: nothing."""

    def _initial_hand_pos(self, rng: np.random.Generator) -> np.ndarray:
        """Where the hand starts the episode (called after `_reset_task`)."""
        return np.asarray(self.cfg.home_pos, np.float64)

    def _task_info(self) -> dict[str, Any]:
        """Task diagnostics after a reset or step; must contain 'success' (bool)."""
        return {"success": False}

    def _reward(self, info: dict[str, Any]) -> float:
        """Dense reward for the step that led to `info` (the base adds the success bonus)."""
        return 0.0

    def _apply_action(self, action: np.ndarray) -> None:
        """Map a clipped action in [-1, 1]^A to hand/gripper/roll targets."""
        self.move_hand(action[:3])

    def expert_action(self) -> np.ndarray:
        """Scripted controller using privileged sim state; returns an action in [-1, 1]^A."""
        raise NotImplementedError(f"{type(self).__name__} has no scripted controller")

    # ------------------------------------------------------------------ helpers
    def spawn_box(self, half_extents, mass: float, rgba, pos, orn=(0, 0, 0, 1),
                  friction: float = 0.8, episode: bool = False) -> int:
        """A dynamic (mass > 0) or static (mass 0) box. episode=True: removed at next reset."""
        p = self.p
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
        body = p.createMultiBody(mass, col, vis, pos, orn)
        p.changeDynamics(body, -1, lateralFriction=friction)
        if episode:
            self._episode_bodies.append(body)
        return body

    def spawn_visual_box(self, half_extents, rgba, pos, orn=(0, 0, 0, 1),
                         episode: bool = False) -> int:
        """A visual-only box (no collision): targets and markers."""
        p = self.p
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba)
        body = p.createMultiBody(0, -1, vis, pos, orn)
        if episode:
            self._episode_bodies.append(body)
        return body

    def ee_pos(self) -> np.ndarray:
        """World position of the grasp point between the fingertips."""
        return np.asarray(self._link_state(self.robot, EE_LINK)[4], np.float64)

    def ee_orn(self) -> np.ndarray:
        return np.asarray(self.p.getLinkState(self.robot, EE_LINK)[5], np.float64)

    def finger_opening(self) -> float:
        """Mean per-finger opening in metres (0 closed, 0.04 open)."""
        return float(np.mean([self.p.getJointState(self.robot, j)[0] for j in FINGER_JOINTS]))

    def hand_contact_points(self, body: int | None = None, links=HAND_LINKS) -> list:
        """Contact points between the given robot links and other bodies (or one body)."""
        if body is None:
            pts = self.p.getContactPoints(bodyA=self.robot)
        else:
            pts = self.p.getContactPoints(bodyA=self.robot, bodyB=body)
        return [c for c in pts if c[3] in links and c[2] != self.robot]

    def in_hand_contact(self, body: int | None = None) -> bool:
        return len(self.hand_contact_points(body)) > 0

    def move_hand(self, delta) -> None:
        """Set the hand target to the measured hand + delta * action_scale (delta in
        [-1, 1]^3), clamped to the workspace box: the reference's action."""
        target = self.ee_pos() + np.asarray(delta, np.float64) * self.cfg.action_scale
        self.hand_target = np.clip(target, self._ws_low, self._ws_high)

    def contact_during_action(self, body: int) -> bool:
        """Whether the hand/fingers touched `body` at any physics step of the last action
        (right after a reset: whether they touch it now)."""
        if self._touched is None:
            return self.in_hand_contact(body)
        return body in self._touched

    @property
    def last_wrench(self) -> np.ndarray:
        return self._wrench.copy()

    # ------------------------------------------------------------------ control
    def _hand_orn(self, roll: float):
        """The hand's orientation: pointing down, turned by hand_yaw + roll about the vertical."""
        return self.p.getQuaternionFromEuler((_HAND_DOWN_EULER[0], _HAND_DOWN_EULER[1],
                                              _HAND_DOWN_EULER[2] + self.cfg.hand_yaw + roll))

    def _ik(self, pos, roll: float, iterations: int = 20) -> list[float]:
        q = self.p.calculateInverseKinematics(
            self.robot, EE_LINK, pos, self._hand_orn(roll),
            lowerLimits=JOINT_LOWER, upperLimits=JOINT_UPPER, jointRanges=JOINT_RANGE,
            restPoses=self.rest_joints, maxNumIterations=iterations, residualThreshold=1e-5,
        )
        return list(q[:7])

    def _command_joints(self, q) -> None:
        p = self.p
        cfg = self.cfg
        p.setJointMotorControlArray(self.robot, ARM_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=q, forces=[cfg.arm_force] * 7,
                                    positionGains=[cfg.arm_gain] * 7)
        p.setJointMotorControlArray(self.robot, FINGER_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=[self.gripper_target] * 2,
                                    forces=list(cfg.finger_forces), positionGains=[0.3, 0.3])

    def _place_hand(self, pos: np.ndarray, opening: float, roll: float) -> None:
        """Teleport the arm so the hand is at pos (IK + resetJointState), velocities zero."""
        p = self.p
        for _ in range(4):  # IK from the current pose: a few resets converge exactly
            q = self._ik(pos, roll, iterations=50)
            for j, qj in zip(ARM_JOINTS, q, strict=True):
                p.resetJointState(self.robot, j, qj)
        if np.linalg.norm(self.ee_pos() - pos) > 1e-3:
            # near the base the null-space IK stops short; plain IK (as the reference's) may not
            for _ in range(4):
                q = list(p.calculateInverseKinematics(self.robot, EE_LINK, pos,
                                                      self._hand_orn(roll),
                                                      maxNumIterations=50)[:7])
                q = list(np.clip(q, JOINT_LOWER, JOINT_UPPER))
                for j, qj in zip(ARM_JOINTS, q, strict=True):
                    p.resetJointState(self.robot, j, qj)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, opening)
        self.hand_target = np.asarray(pos, np.float64).copy()
        self.gripper_target = opening
        self.roll_target = roll
        self._command_joints(q)

    def _raw_wrench(self) -> np.ndarray:
        return np.asarray(self._joint_state(self.robot, FT_JOINT)[2], np.float64)

    # ------------------------------------------------------------------ observation
    def render_rgb(self) -> np.ndarray:
        """The camera image, uint8 (3, S, S)."""
        s = self.cfg.image_size
        renderer = (pybullet.ER_BULLET_HARDWARE_OPENGL if self._egl_plugin is not None
                    else pybullet.ER_TINY_RENDERER)
        view = self._view
        shift = self._faults.camera_shift(getattr(self, "step_count", 0))
        if shift:
            view = self._shifted_view(shift)
        img = self.p.getCameraImage(s, s, view, self._proj, renderer=renderer, shadow=0,
                                    flags=pybullet.ER_NO_SEGMENTATION_MASK)[2]
        rgb = np.asarray(img, np.uint8).reshape(s, s, 4)[:, :, :3]
        return np.ascontiguousarray(rgb.transpose(2, 0, 1))

    def _shifted_view(self, shift: float):
        """The view matrix with the camera (eye and target) moved `shift` m along +y."""
        cfg = self.cfg
        if cfg.camera_ypr is not None:
            target = np.add(cfg.camera_target, (0.0, shift, 0.0))
            return self.p.computeViewMatrixFromYawPitchRoll(target, cfg.camera_distance,
                                                            *cfg.camera_ypr, 2)
        return self.p.computeViewMatrix(np.add(cfg.camera_eye, (0.0, shift, 0.0)),
                                        np.add(cfg.camera_target, (0.0, shift, 0.0)), (0, 0, 1))

    def render(self) -> np.ndarray:
        """gymnasium render(): the current camera image, HWC uint8."""
        return self.render_rgb().transpose(1, 2, 0)

    def _observe(self) -> dict[str, np.ndarray]:
        t0 = time.perf_counter()
        rgb = self.render_rgb()
        self.render_time = time.perf_counter() - t0
        obs = {"rgb": rgb, "wrench": self._wrench.astype(np.float32)}
        return self._faults.apply(obs, self.step_count)

    def _info(self) -> dict[str, Any]:
        info = self._task_info()
        if "success" not in info:
            raise RuntimeError(f"{type(self).__name__}._task_info() must return 'success'")
        info["success"] = bool(info["success"])
        force = float(np.linalg.norm(self._wrench[:3]))
        sim_contact = self._step_contact
        if sim_contact is None:  # right after reset: the current contacts
            sim_contact = self.in_hand_contact()
        self._step_contact = None
        info["failed"] = bool(info.get("failed", False)) and not info["success"]
        info["sim_contact"] = bool(sim_contact)
        if self.cfg.contact_from_wrench:
            info["contact"] = force > self.cfg.contact_force_threshold
        else:
            info["contact"] = info["sim_contact"]
        info["wrench_norm"] = force
        info["ee_pos"] = self.ee_pos()
        info["step"] = self.step_count
        info["substeps"] = self.last_substeps
        return info

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._seed is not None:
            seed, self._seed = self._seed, None  # make(seed=...) seeds the first reset
        super().reset(seed=seed)
        p = self.p
        for body in self._episode_bodies:
            p.removeBody(body)
        self._episode_bodies = []
        p.restoreState(self._snapshot)
        self.gripper_target = GRIPPER_OPEN
        self.roll_target = 0.0
        self._reset_task(self.np_random)
        self._place_hand(self._initial_hand_pos(self.np_random), self.gripper_target,
                         self.roll_target)
        self._wrench = np.zeros(6)
        self.step_count = 0
        self._faults.reset()
        self._needs_reset = False
        # a still hand for `settle_substeps` so that the sensor reading is settled and real
        self._simulate(settle=True)
        obs = self._observe()
        return obs, self._info()

    settle_substeps: ClassVar[int] = 12  # physics steps of the still hand after a reset

    def _simulate(self, settle: bool = False) -> None:
        """Run the physics until the hand is within move_tolerance of hand_target (at most
        max_substeps steps; exactly settle_substeps with settle=True), re-solving IK every
        ik_every steps; wrench = mean over the steps, contact = at any step."""
        t0 = time.perf_counter()
        cfg = self.cfg
        target = self.hand_target
        its = cfg.ik_iterations
        self._command_joints(self._ik(target, self.roll_target, iterations=its))
        total = np.zeros(6)
        touched: set[int] = set()
        tol2 = cfg.move_tolerance ** 2
        n = self.settle_substeps if settle else cfg.max_substeps
        k = 0
        while k < n:
            self._step_sim()
            k += 1
            total += self._raw_wrench()
            # a push is often intermittent: the block slides ahead between steps, so contact
            # counts if it happened at any physics step of the action
            touched |= self._touching()
            if settle:
                continue
            d = self.ee_pos() - target
            if float(d @ d) < tol2 and self._fingers_settled():
                break
            if k % cfg.ik_every == 0 and k < n:
                self._command_joints(self._ik(target, self.roll_target, iterations=its))
        self.last_substeps = k
        self._touched = touched
        self._step_contact = self._contact_from(touched)
        # mean over the action: a rest-to-rest move's inertial force averages out, contact
        # forces during the move stay
        self._wrench = total / k - self._wrench_offset
        self.physics_time = time.perf_counter() - t0

    def _fingers_settled(self) -> bool:
        """The fingers have stopped (reached their target or are blocked by an object)."""
        return all(abs(self._joint_state(self.robot, j)[1]) < 1e-3 for j in FINGER_JOINTS)

    def _touching(self) -> set[int]:
        """Bodies the hand or fingers touch now (peg insertion adds the held peg's)."""
        return {c[2] for c in self._contacts(bodyA=self.robot)
                if c[3] in HAND_LINKS and c[2] != self.robot}

    def _contact_from(self, touched: set[int]) -> bool:
        """The step's contact flag from the bodies the hand touched (override: see peg)."""
        return len(touched) > 0

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (episode over or never started)")
        a = np.asarray(action, np.float32)
        if a.shape != (self.action_dim,):
            raise ValueError(
                f"{self.task} action must have shape ({self.action_dim},), got {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        self._apply_action(a)
        self._simulate()
        self.step_count += 1
        obs = self._observe()
        info = self._info()
        reward = float(self._reward(info))
        terminated = info["failed"]
        if info["success"]:
            reward += self.cfg.success_bonus
            terminated = self.cfg.terminate_on_success
        truncated = not terminated and self.step_count >= self.max_episode_steps
        self._needs_reset = terminated or truncated
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        if getattr(self, "p", None) is not None:
            try:
                if self._egl_plugin is not None:
                    self.p.unloadPlugin(self._egl_plugin)
                self.p.disconnect()
            except pybullet.error:
                pass
            self.p = None

    def __del__(self):
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.close()
