"""NerveNet's Centipede-N as a Gymnasium MuJoCo environment."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from gnnpolicy.robots.centipede_xml import (
    centipede_name,
    centipede_xml,
    check_disabled_legs,
    check_num_legs,
)
from gnnpolicy.robots.facts import Segment

__all__ = ["CentipedeEnv"]

FRAME_SKIP = 5
HEALTHY_Z_RANGE = (0.35, 1.15)
MAX_TORSO_Y_GAP = 0.45
RESET_NOISE = 0.1
MAX_RESAMPLES = 1000


class CentipedeEnv(MujocoEnv):
    """Centipede-N locomotion (NerveNet, ICLR 2018): walk forward along +x.

    The robot and its facts: ``docs/robots.md``. Observation (:attr:`OBSERVATION_LAYOUT`):
    ``qpos[2:]``, ``qvel`` and ``clip(cfrc_ext, -1, 1)`` of every body (the world included).
    Reward: forward velocity of the front
    torso's centre of mass, minus ``2/N`` times the squared action, minus ``2e-3/N`` times the
    squared clipped contact forces, plus 1. The episode terminates when the state is not finite,
    a torso's height leaves ``(0.35, 1.15)`` or two consecutive torsos are 0.45 or more apart in
    y. The 1000-step time limit is added by Gymnasium's registration, as a truncation.

    Args:
        num_legs: number of legs, an integer >= 4.
        disabled_legs: legs whose motors are removed (the legs stay, passive).
        render_mode, width, height: as for any Gymnasium MuJoCo env.

    Example:
        >>> import gymnasium as gym
        >>> import gnnpolicy  # registers the environments
        >>> env = gym.make("gnnpolicy/Centipede-6-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((139,), (16,))
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}

    #: The observation, as :func:`gnnpolicy.make_env` maps it onto the graph's nodes; written by
    #: :meth:`observation`.
    OBSERVATION_LAYOUT = (Segment("qpos", 2), Segment("qvel"), Segment("cfrc_ext"))
    #: Node types shared by every Centipede-N (NerveNet's name stems), so that one policy's
    #: type ids hold for all of them.
    NODE_TYPE_VOCABULARY = ("root", "lefthip", "ankle", "righthip", "body", "bodyupdown")

    def __init__(
        self,
        num_legs: int = 6,
        disabled_legs: Iterable[int] = (),
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ):
        self.num_legs = check_num_legs(num_legs)
        self.disabled_legs = check_disabled_legs(self.num_legs, disabled_legs)
        self.num_torsos = math.ceil(self.num_legs / 2)
        self._xml = centipede_xml(self.num_legs, self.disabled_legs)
        self._compiled = mujoco.MjModel.from_xml_string(self._xml)
        data = mujoco.MjData(self._compiled)
        obs_size = self.observation(data.qpos[None], data.qvel[None], data.cfrc_ext[None]).shape[1]
        observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float64)
        # The model is built from the XML string in _initialize_simulation: the path is unused.
        super().__init__(
            os.devnull, FRAME_SKIP, observation_space, render_mode=render_mode,
            width=width, height=height, default_camera_config={"distance": 8.0, "elevation": -25.0},
        )
        self._torso_ids = np.array(
            [self.model.body(f"torso_{k}").id for k in range(self.num_torsos)]
        )
        self._front_torso = self._torso_ids[-1]
        self._ctrl_cost_weight = 2.0 / self.num_legs
        self._contact_cost_weight = 2e-3 / self.num_legs
        bodyupdown = [
            self.model.joint(f"bodyupdown_{k}").qposadr[0] for k in range(1, self.num_torsos)
        ]
        # Reset noise scale per qpos entry: the bodyupdown joints and qpos[5] get less.
        self._qpos_noise = np.full(self.model.nq, RESET_NOISE)
        self._qpos_noise[bodyupdown + [5]] = RESET_NOISE / (self.num_torsos - 1)

    def _initialize_simulation(self):
        model = self._compiled
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    @property
    def forward_position(self) -> float:
        """The x position of the front torso's centre of mass, whose velocity the reward pays."""
        return float(self.data.xipos[self._front_torso, 0])

    @property
    def robot_name(self) -> str:
        """``Centipede-6``, ``CpCentipede-8`` (NerveNet's disabled robot), or ``Centipede-6 (legs
        [2] disabled)``."""
        return centipede_name(self.num_legs, self.disabled_legs)

    @property
    def xml(self) -> str:
        """The MJCF this env was built from."""
        return self._xml

    def _evaluate(self, qpos, qvel, cfrc_ext, torso_xpos, x_before, x_after, action):
        """Observation, reward, termination and reward terms from the state after a step.

        Every argument has a leading batch dimension, so one env (a batch of 1) and
        :meth:`batch_step` share this code.
        """
        obs = self.observation(qpos, qvel, cfrc_ext)
        contact = np.clip(cfrc_ext, -1.0, 1.0).reshape(len(qpos), -1)
        forward = (x_after - x_before) / self.dt
        ctrl_cost = self._ctrl_cost_weight * np.square(action).sum(axis=1)
        contact_cost = self._contact_cost_weight * np.square(contact).sum(axis=1)
        reward = forward - ctrl_cost - contact_cost + 1.0
        finite = np.isfinite(qpos).all(axis=1) & np.isfinite(qvel).all(axis=1)
        z, y = torso_xpos[..., 2], torso_xpos[..., 1]
        upright = ((z > HEALTHY_Z_RANGE[0]) & (z < HEALTHY_Z_RANGE[1])).all(axis=1)
        aligned = (np.abs(np.diff(y, axis=1)) < MAX_TORSO_Y_GAP).all(axis=1)
        terminated = ~(finite & upright & aligned)
        terms = {"reward_forward": forward, "reward_ctrl": -ctrl_cost, "reward_contact": -contact_cost}
        return obs, reward, terminated, terms

    def _is_healthy(self) -> bool:
        d = self.data
        _, _, terminated, _ = self._evaluate(
            d.qpos[None], d.qvel[None], d.cfrc_ext[None], d.xpos[None, self._torso_ids],
            np.zeros(1), np.zeros(1), np.zeros((1, self.model.nu)),
        )
        return not terminated[0]

    @staticmethod
    def observation(qpos: np.ndarray, qvel: np.ndarray, cfrc_ext: np.ndarray) -> np.ndarray:
        """The observations of a batch of states, laid out as :attr:`OBSERVATION_LAYOUT`.

        Shapes: ``qpos [B, nq]``, ``qvel [B, nv]``, ``cfrc_ext [B, nbody, 6]`` -> ``[B, obs]``.
        """
        contact = np.clip(cfrc_ext, -1.0, 1.0).reshape(len(qpos), -1)
        return np.concatenate([qpos[:, 2:], qvel, contact], axis=1)

    def _get_obs(self) -> np.ndarray:
        d = self.data
        return self.observation(d.qpos[None], d.qvel[None], d.cfrc_ext[None])[0]

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if not np.isfinite(action).all():  # MuJoCo would reset the physics silently and the robot jump to its start
            raise ValueError(f"the action has non-finite entries at indices {np.flatnonzero(~np.isfinite(action)).tolist()}: "
                             "a policy's NaN or infinite output")
        x_before = self.data.xipos[self._front_torso, 0]
        self.do_simulation(action, self.frame_skip)
        d = self.data
        x_after = d.xipos[self._front_torso, 0]
        obs, reward, terminated, terms = self._evaluate(
            d.qpos[None], d.qvel[None], d.cfrc_ext[None], d.xpos[None, self._torso_ids],
            np.array([x_before]), np.array([x_after]), action[None],
        )
        info = {key: float(value[0]) for key, value in terms.items()}
        info["x_position"] = float(x_after)
        if self.render_mode == "human":
            self.render()
        return obs[0], float(reward[0]), bool(terminated[0]), False, info

    @staticmethod
    def batch_step(envs: list[CentipedeEnv], actions: np.ndarray, run_chunks):
        """Step many Centipede envs of one model at once.

        The physics runs through ``run_chunks(fn)``, which calls ``fn(start, stop)`` on
        slices of ``envs`` that cover them (on worker threads: MuJoCo releases the GIL); the
        observation, reward and termination are then computed for the whole batch in numpy.

        Returns:
            ``(obs [B, obs_dim], reward [B], terminated [B])``.
        """
        first = envs[0]
        front, torsos, frame_skip = first._front_torso, first._torso_ids, first.frame_skip
        datas = [env.data for env in envs]
        x_before = np.array([d.xipos[front, 0] for d in datas])

        def physics(start: int, stop: int) -> None:
            for env, action in zip(envs[start:stop], actions[start:stop]):
                env._step_mujoco_simulation(action, frame_skip)

        run_chunks(physics)
        obs, reward, terminated, _ = first._evaluate(
            np.stack([d.qpos for d in datas]),
            np.stack([d.qvel for d in datas]),
            np.stack([d.cfrc_ext for d in datas]),
            np.stack([d.xpos[torsos] for d in datas]),
            x_before,
            np.array([d.xipos[front, 0] for d in datas]),
            actions,
        )
        return obs, reward, terminated

    def reset_model(self):
        for _ in range(MAX_RESAMPLES):
            qpos = self.init_qpos + self.np_random.uniform(-1.0, 1.0, self.model.nq) * self._qpos_noise
            qvel = RESET_NOISE * self.np_random.standard_normal(self.model.nv)
            self.set_state(qpos, qvel)
            if self._is_healthy():
                break
        else:  # pragma: no cover - the noise is far too small for this to happen
            raise RuntimeError(f"no healthy reset state found in {MAX_RESAMPLES} samples")
        mujoco.mj_rnePostConstraint(self.model, self.data)  # real contact forces from the start
        return self._get_obs()
