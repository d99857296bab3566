"""A Brax environment (MJX backend) for any task, design and reward program.

The physics, observation, metrics and termination come from the Task; the morphology from the
design's MJCF; the training reward from a reward program with the contract's signature. The
reward-agnostic score terms (2-D and 3-D distance from the origin) are written into
`state.metrics` every step, so Brax's evaluator sums them into S and S_3d over each episode.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jp

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
from brax.envs.base import PipelineEnv, State
from brax.io import mjcf

from shared.rewards.compile import compile_reward, split_reward
from shared.tasks.base import Task

# Keys of state.metrics that every environment reports (per step; the evaluator sums them).
SCORE_2D = "distance_2d"
SCORE_3D = "distance_3d"
REWARD_COMPONENT_PREFIX = "reward/"


class CoDesignEnv(PipelineEnv):
    """Train a policy for (task, design, reward)."""

    def __init__(self, task: Task, xml: str, reward_fn: Callable | None = None,
                 terminate_when_unhealthy: bool = True):
        import mujoco

        self.task = task
        self.xml = xml
        super().__init__(sys=mjcf.loads(xml), backend="mjx", n_frames=task.physics.n_frames)
        self._init_q = jp.asarray(mujoco.MjModel.from_xml_string(xml).key_qpos[0], dtype=jp.float32)
        self._reward_fn = reward_fn if reward_fn is not None else compile_reward(task.stock_reward_source())
        self._terminate = terminate_when_unhealthy

    @classmethod
    def from_design(cls, task: Task, params: Sequence[float], reward_fn: Callable | None = None,
                    physics: str | None = None, **kwargs) -> CoDesignEnv:
        return cls(task, task.design_space.to_xml(params, physics), reward_fn, **kwargs)

    def with_model(self, sys, init_q: jax.Array | None = None, reward_fn: Callable | None = None) -> CoDesignEnv:
        """A shallow copy of this env with another compiled model (a Brax `System`, possibly traced, e.g. one
        candidate's slice of a stacked batch), initial pose and reward function; None keeps this env's.

        Physics, observation, metrics and termination stay this env's; `xml` still describes the original
        design. This is how the batched trainers give each candidate its own design and reward inside one
        traced program (the technique of Brax's DomainRandomizationVmapWrapper).
        """
        import copy

        env = copy.copy(self)
        env.sys = sys
        if init_q is not None:
            env._init_q = init_q
        if reward_fn is not None:
            env._reward_fn = reward_fn
        return env

    # ---- Brax API ---------------------------------------------------------------------------
    def reset(self, rng: jax.Array) -> State:
        rng_q, rng_qd = jax.random.split(rng)
        t = self.task
        noise = jax.random.uniform(rng_q, (self.sys.nq,), minval=-t.reset_noise_pos, maxval=t.reset_noise_pos)
        if t.root_z_qpos is not None:
            # Stock Brax adds symmetric noise to the height too, which starts bodies inside the floor.
            noise = noise.at[t.root_z_qpos].set(jp.abs(noise[t.root_z_qpos]))
        q = self._init_q + noise
        if t.reset_vel_gaussian:
            qd = t.reset_noise_vel * jax.random.normal(rng_qd, (self.sys.nv,))
        else:
            qd = jax.random.uniform(rng_qd, (self.sys.nv,), minval=-t.reset_noise_vel, maxval=t.reset_noise_vel)
        pipeline_state = self.pipeline_init(q, qd)
        obs = t.observation(pipeline_state)
        zero_action = jp.zeros(self.sys.nu)
        # The reward's component keys are only known by calling it once; zero them for the reset state.
        _, components = self._reward(pipeline_state, pipeline_state, obs, zero_action, zero_action)
        metrics = self._step_metrics(pipeline_state, zero_action, components)
        metrics = jax.tree_util.tree_map(jp.zeros_like, metrics)
        info = {"prev_action": zero_action}
        return State(pipeline_state, obs, jp.zeros(()), jp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        prev = state.pipeline_state
        pipeline_state = self.pipeline_step(prev, action)
        obs = self.task.observation(pipeline_state)
        reward, components = self._reward(prev, pipeline_state, obs, action, state.info["prev_action"])
        done = 1.0 - self.task.is_healthy(pipeline_state).astype(jp.float32) if self._terminate else jp.zeros(())
        # Keep keys that wrappers added at reset (Brax's evaluator adds "reward").
        metrics = {**state.metrics, **self._step_metrics(pipeline_state, action, components)}
        info = {**state.info, "prev_action": action}
        return state.replace(pipeline_state=pipeline_state, obs=obs, reward=reward, done=done,
                             metrics=metrics, info=info)

    # ---- internals --------------------------------------------------------------------------
    def _reward(self, prev, pipeline_state, obs, action, prev_action):
        task_metrics = self.task.metrics(prev, pipeline_state, action, self.dt)
        reward, components = split_reward(self._reward_fn(obs, action, prev_action, self.dt, task_metrics))
        reward = jp.asarray(reward, dtype=jp.float32).reshape(())
        # A non-finite reward would poison every later update: train on 0 instead and count it.
        finite = jp.isfinite(reward)
        components = {k: jp.asarray(v, dtype=jp.float32).reshape(()) for k, v in components.items()}
        components["nonfinite"] = 1.0 - finite.astype(jp.float32)
        return jp.where(finite, reward, 0.0), components

    def _step_metrics(self, pipeline_state, action, components) -> dict[str, jax.Array]:
        torso = pipeline_state.x.pos[0]
        origin_3d = torso if self.task.score_3d_includes_height else torso.at[2].set(0.0)
        metrics = {
            SCORE_2D: jp.linalg.norm(torso[:2]),
            SCORE_3D: jp.linalg.norm(origin_3d),
            "x_position": torso[0],
            "y_position": torso[1],
            "forward_velocity": pipeline_state.xd.vel[0, 0],
            "control_energy": jp.sum(jp.square(action)) * self.dt,
            "uprightness": self.task.uprightness(pipeline_state),
        }
        metrics.update({REWARD_COMPONENT_PREFIX + k: v for k, v in components.items()})
        return metrics
