"""The reaching tasks of Oliva et al.'s CNN-GN paper as Gymnasium MuJoCo environments, with a
top-down grayscale camera image in every observation.

``PlanarReachEnv`` (``gnnpolicy/PlanarReach-v0``): a planar two-link arm reaches a target in its
disc; ``ArmReachEnv`` (``gnnpolicy/ArmReach-v0``): a 7-DoF arm of the iiwa 14's kinematics
reaches a target on the ground with its first six joints (the seventh is locked). Both command
joint velocities; reward ``-distance(end effector, target)`` every step, plus ``bonus`` and
termination once within ``threshold``; the time limit (300 / 500 steps) is Gymnasium's
registration, a truncation. Facts and choices: docs/reach.md.

Observation (a ``Dict`` space):

* ``pixels``: ``[H, W, 1]`` uint8, the camera above the scene (arm and target visible;
  ``image_size=`` sets H = W, ``pixels=False`` leaves the images out);
* ``joints``: per controlled joint its angle, then per joint its velocity (then, for the 7-DoF
  arm, the end-effector position), the graph observation's input (:attr:`OBSERVATION_LAYOUT`);
* ``target``: the target's ``(x, y)``;
* ``state``: the full numeric state (``joints`` and ``target``; the 7-DoF arm's ``joints`` hold
  the end effector's position).
"""

from __future__ import annotations

import importlib.util
import os
import threading

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from gnnpolicy.robots.reach_xml import IIWA_JOINTS, PLANAR_LINKS, arm_reach_xml, planar_reach_xml
from gnnpolicy.robots.facts import Segment

__all__ = ["ReachEnv", "PlanarReachEnv", "ArmReachEnv", "ReachBatch", "ThreadRenderer", "gl_renderer"]

FRAME_SKIP = 5  # 0.05 s per step at the 0.01 s timestep
#: The state a copy's physics goes on from: ``mujoco.batch.Batch``'s rows (warm start included).
STATE_SIG = mujoco.mjtState.mjSTATE_INTEGRATION
GRAY = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R 601 luma, as PIL's "L"


class ThreadRenderer(mujoco.Renderer):
    """A ``mujoco.Renderer`` that frees its GL context only on the thread that made it (an EGL
    context is current on one thread; freed from another, it fails). Close it on its own thread;
    one garbage-collected elsewhere is freed with the process."""

    def __init__(self, *args, **kwargs):
        self._owner = threading.get_ident()
        super().__init__(*args, **kwargs)

    def __del__(self):
        if threading.get_ident() == getattr(self, "_owner", None) and hasattr(self, "_mjr_context"):
            super().__del__()  # (no _mjr_context: its __init__ failed, nothing to free)


def _load_triton_first() -> None:
    """Mesa's software EGL (llvmpipe) and Triton (torch.compile's GPU backend, installed with
    torch) each load an LLVM; Triton imported after a GL context exists can crash the process
    (a segmentation fault), so where it is installed it loads first."""
    if importlib.util.find_spec("triton") is not None:
        import triton  # noqa: F401


def gl_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """A :class:`ThreadRenderer` of ``size`` x ``size`` pixels, with an error that names ``MUJOCO_GL``
    when no GL backend starts."""
    _load_triton_first()
    try:
        return ThreadRenderer(model, size, size)
    except Exception as err:  # mujoco raises various errors when no GL context can be made
        context = getattr(mujoco, "GLContext", None)
        backend = context.__module__.rsplit(".", 1)[-1] if context is not None and context.__module__ != "mujoco.gl_context" else "no"
        raise RuntimeError(
            f"no off-screen GL context could be made for the camera images: mujoco loaded its {backend!r} GL "
            f"backend (MUJOCO_GL is {os.environ.get('MUJOCO_GL', 'unset')!r} now; mujoco reads it when first "
            f"imported): {err}. Set MUJOCO_GL=egl (with the EGL libraries, e.g. apt-get install libegl1) or "
            "MUJOCO_GL=osmesa before mujoco is imported (gnnpolicy.process.set_process_defaults() sets egl on Linux)"
        ) from err


class ReachEnv(MujocoEnv):
    """A reaching task with a camera image (module docstring); subclasses give the model."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}
    #: The observation key the graph observation reads (gnnpolicy.make_env).
    GRAPH_INPUT = "joints"
    #: the task's bonus and threshold, set by each subclass
    BONUS: float = 0.0
    THRESHOLD: float = 0.2
    #: The camera of the run videos (gnnpolicy.training.video): the one above the scene.
    VIDEO_CAMERA = "top"
    #: The largest distance of a target from the base: ``target / TARGET_RADIUS`` is in the unit
    #: disc, the image encoder's normalised label.
    TARGET_RADIUS: float = 1.0

    def __init__(self, xml: str, controlled: int, *, image_size: int = 100, pixels: bool = True,
                 render_mode: str | None = None, width: int = 480, height: int = 480):
        self._compiled = mujoco.MjModel.from_xml_string(xml)
        self.image_size = image_size
        self.with_pixels = pixels
        self.controlled = controlled
        self._renderers = threading.local()
        self.renderer_provider = None  # a callable giving this thread's renderer (the batched env sets it)
        self.target = np.zeros(2)
        super().__init__(os.devnull, FRAME_SKIP, spaces.Dict({}), render_mode=render_mode, width=width,
                         height=height, default_camera_config={"distance": 3.0, "elevation": -60.0})
        self._ee = self.model.site("end_effector").id
        low, high = self.model.actuator_ctrlrange[:controlled].T
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        sizes = {key: value.shape for key, value in self._numeric().items()}
        self.observation_space = spaces.Dict({
            **({"pixels": spaces.Box(0, 255, (image_size, image_size, 1), dtype=np.uint8)} if pixels else {}),
            **{key: spaces.Box(-np.inf, np.inf, shape, dtype=np.float64) for key, shape in sizes.items()},
        })

    def _initialize_simulation(self):
        model = self._compiled
        if self.render_mode is not None:  # watching: Gymnasium's viewer needs its own size; else the image's
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    # ---------------------------------------------------------------- what a subclass gives
    def sample_target(self) -> np.ndarray:
        raise NotImplementedError

    def reachable(self, target: np.ndarray) -> bool:
        raise NotImplementedError

    #: whether ``joints`` ends with the end effector's position (the 7-DoF arm's)
    JOINTS_WITH_END_EFFECTOR = False

    def numeric(self, q, qdot, ee, target) -> dict[str, np.ndarray]:
        """The numeric observations from the controlled joints' angles and velocities, the end
        effector and the target, each with any leading batch dimensions."""
        joints = np.concatenate([q, qdot, ee] if self.JOINTS_WITH_END_EFFECTOR else [q, qdot], axis=-1)
        return {"joints": joints, "target": np.array(target), "state": np.concatenate([joints, target], axis=-1)}

    def distance_from(self, ee, target) -> np.ndarray:
        """From end effector(s) ``ee`` (``[..., 3]``) to target(s) ``[..., 2]``: in the plane for the
        planar arm, to the target on the ground (z = 0) for the 7-DoF arm."""
        squared = ((ee[..., :2] - target) ** 2).sum(-1)
        return np.sqrt(squared if self.PLANAR else squared + ee[..., 2] ** 2)

    def _numeric(self) -> dict[str, np.ndarray]:
        c = self.controlled
        return self.numeric(self.data.qpos[:c], self.data.qvel[:c], self.data.site_xpos[self._ee], self.target)

    # ---------------------------------------------------------------- the task
    @property
    def end_effector(self) -> np.ndarray:
        """The end effector's world position (x, y, z)."""
        return self.data.site_xpos[self._ee].copy()

    def distance(self, target=None) -> float:
        """From the end effector to the target (or to ``target``): at z = 0 for the 7-DoF arm, in
        the plane for the planar arm."""
        return float(self.distance_from(self.end_effector, self.target if target is None else np.asarray(target)))

    PLANAR = True

    def step(self, action):
        if not np.isfinite(np.asarray(action, dtype=np.float64)).all():  # MuJoCo would reset the physics silently
            raise ValueError(f"the action has non-finite entries: {np.asarray(action).tolist()}")
        self._advance(action)
        distance = self.distance()
        reached = distance <= self.THRESHOLD
        reward = -distance + (self.BONUS if reached else 0.0)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, bool(reached), False, {"distance": distance, "is_success": bool(reached)}

    def _advance(self, action) -> None:
        """One step: the clipped command for ``frame_skip`` physics steps, then the kinematics of
        the new state (the end effector and the image show where the arm is now)."""
        self.data.ctrl[:] = np.clip(action, self.action_space.low, self.action_space.high)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_kinematics(self.model, self.data)

    @classmethod
    def make_batch(cls, envs: list[ReachEnv], num_threads: int) -> ReachBatch:
        """:class:`~gnnpolicy.envs.BatchedMujocoEnv`'s stepper of many copies (:class:`ReachBatch`)."""
        return ReachBatch(envs, num_threads)

    def reset_model(self):
        self.set_state(self.init_qpos.copy(), np.zeros(self.model.nv))
        target = self.sample_target()
        while self.distance(target) <= self.THRESHOLD:  # reached at the start: a bonus for nothing
            target = self.sample_target()
        self.set_target(target)
        return self._get_obs()

    def set_target(self, target) -> None:
        """Put the target at ``(x, y)``; raises when the arm cannot reach it."""
        target = np.array(target, dtype=np.float64).reshape(-1)
        if target.shape != (2,) or not self.reachable(target):
            raise ValueError(f"target {target.tolist()} is outside the arm's reach: {self.reach_description}")
        self.target = target
        self.data.mocap_pos[0, :2] = target
        mujoco.mj_forward(self.model, self.data)

    def reset(self, *, seed=None, options=None):
        """As Gymnasium's; ``options={"target": (x, y)}`` places the target."""
        obs, info = super().reset(seed=seed)
        if options and options.get("target") is not None:
            self.set_target(options["target"])
            obs = self._get_obs()
        return obs, info

    def restore_from_data(self) -> None:
        """Read the target back from the physics state (after ``mj_setState``: a resumed run)."""
        self.target = self.data.mocap_pos[0, :2].copy()

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {"pixels": self.pixels(), **self._numeric()} if self.with_pixels else self._numeric()

    def pixels(self) -> np.ndarray:
        """The top camera's grayscale image, ``[size, size, 1]`` uint8."""
        renderer = self.renderer_provider() if self.renderer_provider is not None else self._own_renderer()
        renderer.update_scene(self.data, camera="top")
        rgb = renderer.render()
        return (rgb.astype(np.float32) @ GRAY).round().astype(np.uint8)[..., None]

    def _own_renderer(self) -> mujoco.Renderer:
        renderer = getattr(self._renderers, "renderer", None)
        if renderer is None:  # one per thread: an EGL context is current on one thread only
            renderer = self._renderers.renderer = gl_renderer(self.model, self.image_size)
        return renderer

    def close(self):
        renderer = getattr(self._renderers, "renderer", None)
        if renderer is not None:
            renderer.close()
            self._renderers.renderer = None
        super().close()


class PlanarReachEnv(ReachEnv):
    """The planar two-link arm (links 0.5 m and 0.5 m, base at the origin), joint velocities
    within +-1 rad/s, from the fixed start (0, 0) (stretched along +x) to a target drawn
    uniformly in the disc it reaches (redrawn when within 0.2 m of the start); +300 and the end
    within 0.2 m; 300 steps.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("gnnpolicy/PlanarReach-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, obs["joints"].shape, env.action_space.shape
        ((100, 100, 1), (4,), (2,))
    """

    BONUS = 300.0
    THRESHOLD = 0.2
    PLANAR = True
    TARGET_RADIUS = float(sum(PLANAR_LINKS))
    #: ``joints``: the two angles, then the two velocities: one node per joint.
    OBSERVATION_LAYOUT = (Segment("qpos"), Segment("qvel"))
    #: The base (the graph's root, no features) and the joints, whose weights a GNN shares.
    NODE_TYPE_VOCABULARY = ("root", "joint")

    def __init__(self, image_size: int = 100, pixels: bool = True, render_mode: str | None = None,
                 width: int = 480, height: int = 480):
        self.links = PLANAR_LINKS
        super().__init__(planar_reach_xml(image_size), 2, image_size=image_size, pixels=pixels,
                         render_mode=render_mode, width=width, height=height)

    @property
    def reach_description(self) -> str:
        return f"within {sum(self.links):.2f} m of the base (the disc the 0.5 + 0.5 m arm reaches)"

    def reachable(self, target) -> bool:
        return bool(np.linalg.norm(target) <= sum(self.links))

    def sample_target(self) -> np.ndarray:
        radius = sum(self.links) * np.sqrt(self.np_random.uniform())  # uniform in the disc
        angle = self.np_random.uniform(-np.pi, np.pi)
        return radius * np.array([np.cos(angle), np.sin(angle)])

    @property
    def end_effector_fk(self) -> np.ndarray:
        """The end effector's (x, y) from the joint angles (forward kinematics)."""
        q1, q2 = self.data.qpos[:2]
        l1, l2 = self.links
        return np.array([l1 * np.cos(q1) + l2 * np.cos(q1 + q2), l1 * np.sin(q1) + l2 * np.sin(q1 + q2)])


class ArmReachEnv(ReachEnv):
    """The 7-DoF arm (the iiwa 14's chain of capsules, base at the origin) from its home posture
    ``(0, pi/4, 0, -pi/2, 0, 0, 0)``, the first six joints in velocity within the datasheet's
    speeds (the seventh, which does not move the end effector's position, locked at 0), to a
    target on the ground drawn uniformly in the ring 0.35 to 0.85 m around the base;
    +10 and the end within 0.2 m; 500 steps. ``joints`` ends with the end effector's position,
    which the graph observation gives to every joint's node.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("gnnpolicy/ArmReach-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["pixels"].shape, obs["joints"].shape, env.action_space.shape
        ((100, 100, 1), (15,), (6,))
    """

    BONUS = 10.0
    THRESHOLD = 0.2
    PLANAR = False
    JOINTS_WITH_END_EFFECTOR = True
    HOME = (0.0, np.pi / 4, 0.0, -np.pi / 2, 0.0, 0.0)  # joints 1-6 of the iiwa's home; joint 7 is locked at 0
    RING = (0.35, 0.85)
    TARGET_RADIUS = RING[1]
    #: ``joints``: six angles, six velocities, then the end effector's (x, y, z) for every node.
    OBSERVATION_LAYOUT = (Segment("qpos", 0, 6), Segment("qvel", 0, 6), Segment("broadcast", size=3))
    #: The base (no features), and the joints, whose weights a GNN shares.
    NODE_TYPE_VOCABULARY = ("root", "joint")

    def __init__(self, image_size: int = 100, pixels: bool = True, render_mode: str | None = None,
                 width: int = 480, height: int = 480):
        super().__init__(arm_reach_xml(image_size), 6, image_size=image_size, pixels=pixels,
                         render_mode=render_mode, width=width, height=height)
        self.init_qpos = np.array(self.HOME)
        self.joint_ranges = np.array([limit for _, _, limit in IIWA_JOINTS])

    @property
    def reach_description(self) -> str:
        return f"on the ground {self.RING[0]} to {self.RING[1]} m from the base"

    def reachable(self, target) -> bool:
        return bool(self.RING[0] <= np.linalg.norm(target) <= self.RING[1])

    def sample_target(self) -> np.ndarray:
        low, high = self.RING
        radius = np.sqrt(self.np_random.uniform(low**2, high**2))  # uniform in the ring's area
        angle = self.np_random.uniform(-np.pi, np.pi)
        return radius * np.array([np.cos(angle), np.sin(angle)])


class ReachBatch:
    """Copies of a reaching task stepped together by ``mujoco.batch.Batch``: the physics of all
    copies in one call on ``num_threads`` threads (bit-identical to stepping each copy's own
    ``MjData``), the observations, rewards and terminations for the whole batch in numpy.

    Between calls the batch's state rows hold the copies' state, stepped on the first copy's
    model (each copy compiles the same one; a later change to one copy's model is not seen).
    With images, each copy's ``MjData`` is brought up to date on the worker threads before its
    image is rendered. Without, :meth:`write_envs` brings them up to date on demand
    (:attr:`BatchedMujocoEnv.envs <gnnpolicy.envs.BatchedMujocoEnv.envs>` calls it) and
    :meth:`read_envs` reads copies back into the rows (after a reset, a restore, or a read through
    ``envs`` that may have written to them).
    """

    def __init__(self, envs: list[ReachEnv], num_threads: int):
        from mujoco import batch

        first = envs[0]
        self.envs, self.first = envs, first
        self.batch = batch.Batch(first.model, len(envs), nthread=num_threads)
        if self.batch.nstate != mujoco.mj_stateSize(first.model, STATE_SIG):
            raise RuntimeError("mujoco.batch.Batch's state rows are not mjSTATE_INTEGRATION's: a MuJoCo "
                               f"this code does not know ({mujoco.__version__})")
        c = first.controlled
        self._q, self._qdot = self.batch.bind("qpos")[:, :c], self.batch.bind("qvel")[:, :c]
        self._ctrl = self.batch.bind("ctrl")[:, :c]
        self._target = self.batch.bind("mocap_pos")[:, 0, :2]
        self._site_xpos = self.batch.bind("site_xpos")
        self.stale = False  # whether the copies' MjData lag the state rows
        self.read_envs(range(len(envs)))

    def read_envs(self, indices) -> None:
        """Read these copies' state from their ``MjData`` into the rows."""
        for i in indices:
            env = self.envs[i]
            mujoco.mj_getState(env.model, env.data, self.batch.state[i], STATE_SIG)

    def write_envs(self) -> None:
        """Write the rows into the copies' ``MjData`` (their kinematics and targets too)."""
        if self.stale:
            self._write(0, len(self.envs))
            self.stale = False

    def _write(self, start: int, stop: int) -> None:
        for i in range(start, stop):
            env = self.envs[i]
            mujoco.mj_setState(env.model, env.data, self.batch.state[i], STATE_SIG)
            mujoco.mj_kinematics(env.model, env.data)
            env.restore_from_data()

    def step(self, actions: np.ndarray, run_chunks) -> tuple[dict, np.ndarray, np.ndarray]:
        """One env step of every copy: ``frame_skip`` physics steps of ``actions`` (within the
        bounds: :class:`~gnnpolicy.envs.BatchedMujocoEnv` clips them), then the kinematics of the
        new state. Returns ``(obs, reward, terminated)``."""
        first = self.first
        self._ctrl[:] = actions
        self.stale = True  # from here on (a failed step too: the copies that did not fail moved on)
        self.batch.step(nstep=first.frame_skip, stage=mujoco.mjtStage.mjSTAGE_POS)
        ee = self._site_xpos[:, first._ee]
        obs = first.numeric(self._q, self._qdot, ee, self._target)
        if first.with_pixels:
            def render(start: int, stop: int):
                self._write(start, stop)
                return [self.envs[i].pixels() for i in range(start, stop)]

            obs["pixels"] = np.stack([image for chunk in run_chunks(render) for image in chunk])
            self.stale = False
        distance = first.distance_from(ee, self._target)
        reached = distance <= first.THRESHOLD
        return obs, -distance + np.where(reached, first.BONUS, 0.0), reached
