"""The reference rollout a reward program is dry-run on.

A short rollout of the task's default design (`rollout_envs` environments x `rollout_steps` steps of
uniform random actions in [-1, 1]) in `CoDesignEnv` with a zero reward, recording for every step the
exact inputs the environment hands the reward: obs, action, prev_action, dt and the task's metrics.
Random actions do not depend on the reward, so a program evaluated on these samples sees what it would
see inside the environment's step.

The rollout is trusted code (no reward program runs in it), produced once per key (task, design, rollout
size, seed, library versions, source of the task and environment) by a separate limited process
(`python -m shared.rewards.trajectory`), and stored as plain arrays (`.npz`, loaded without pickle).
Every later dry run then pays only for JAX start-up and compiling the reward, not the physics.
Samples after an environment's termination step, and samples with non-finite physics, are dropped:
training resets those environments, so their reward is never used.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import sys
import tempfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from shared.rewards.child_process import child_environment, run_limited
from shared.rewards.limits import CheckLimits
from shared.tasks.base import Task

FORMAT_VERSION = 1
METRIC_PREFIX = "metric__"


class TrajectoryError(RuntimeError):
    """The reference rollout could not be produced (an infrastructure failure, not the program's)."""


@dataclass(frozen=True)
class Trajectory:
    """Valid samples of the reference rollout, flattened over (step, env)."""

    obs: np.ndarray
    action: np.ndarray
    prev_action: np.ndarray
    metrics: dict[str, np.ndarray]
    step: np.ndarray  # 1-based environment step of each sample
    env: np.ndarray  # environment index of each sample
    dt: float

    @property
    def n(self) -> int:
        return int(self.obs.shape[0])

    def sample(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        return self.obs[i], self.action[i], self.prev_action[i], {k: v[i] for k, v in self.metrics.items()}


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "absent"


def trajectory_key(task: Task, limits: CheckLimits) -> str:
    """A digest of everything the rollout depends on."""
    import jax

    import shared.envs.codesign_env as env_module
    import shared.tasks.base as base_module

    task_module = sys.modules[type(task).__module__]
    sources = [Path(m.__file__).read_bytes() for m in (task_module, env_module, base_module)]
    facts = {
        "format": FORMAT_VERSION,
        "task": task.name,
        "design_xml": hashlib.sha256(task.design_space.to_xml(task.design_space.default).encode()).hexdigest(),
        "envs": limits.rollout_envs, "steps": limits.rollout_steps, "seed": limits.rollout_seed,
        "platform": limits.platform,
        "versions": [jax.__version__, _version("brax"), _version("mujoco"), _version("mujoco-mjx"), np.__version__],
        "sources": [hashlib.sha256(s).hexdigest() for s in sources],
    }
    return hashlib.sha256(json.dumps(facts, sort_keys=True).encode()).hexdigest()[:20]


def trajectory_path(task: Task, limits: CheckLimits) -> Path:
    return Path(limits.trajectory_dir) / f"{task.name}-{trajectory_key(task, limits)}.npz"


def ensure_trajectory(task: Task, limits: CheckLimits) -> tuple[Path, dict]:
    """The rollout file for (task, limits), produced by a limited child process if it is missing.

    Returns the path and facts about its production ({} when it already existed)."""
    path = trajectory_path(task, limits)
    if path.exists():
        return path, {}
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # concurrent checks of one task produce it once
        if path.exists():
            return path, {}
        request = {"task": task.name, "envs": limits.rollout_envs, "steps": limits.rollout_steps,
                   "seed": limits.rollout_seed, "out": str(path)}
        with tempfile.TemporaryDirectory(prefix="d2c-trajectory-") as work:
            outcome = run_limited([sys.executable, "-s", "-m", "shared.rewards.trajectory"],
                                  stdin=json.dumps(request).encode(), workdir=Path(work),
                                  timeout_s=limits.trajectory_timeout_s, memory_mb=max(limits.memory_mb, 4096),
                                  cpu_s=int(limits.trajectory_timeout_s * 4),
                                  env=child_environment(limits.platform), data_limit=limits.platform == "cpu")
        if outcome.returncode != 0 or not path.exists():
            why = ("timed out" if outcome.timed_out else "ran out of memory" if outcome.memory_exceeded
                   else f"exited with {outcome.signal_name or outcome.returncode}")
            last = [ln for ln in outcome.stderr_tail.splitlines() if ln.strip()][-3:]
            raise TrajectoryError(f"the reference rollout of {task.name} {why}: {' | '.join(last)}")
        return path, {"pid": outcome.pid, "wall_s": outcome.wall_s, "peak_rss_mb": outcome.peak_rss_mb}


def load_trajectory(path: Path) -> Trajectory:
    """The valid samples of a rollout file (plain arrays; pickles are refused)."""
    with np.load(path, allow_pickle=False) as data:
        valid = data["valid"]
        metrics = {k[len(METRIC_PREFIX):]: data[k][valid] for k in data.files if k.startswith(METRIC_PREFIX)}
        steps, envs = np.nonzero(valid)
        return Trajectory(obs=data["obs"][valid], action=data["action"][valid],
                          prev_action=data["prev_action"][valid], metrics=metrics, step=steps + 1, env=envs,
                          dt=float(data["dt"]))


def generate(task_name: str, n_envs: int, n_steps: int, seed: int, reward_fn=None) -> dict[str, np.ndarray]:
    """Run the reference rollout (trusted code only) and return its arrays, step-major (T, n, ...).

    The reference uses a zero reward. Given a (checked) `reward_fn`, the environment runs that reward
    instead and the arrays also hold what the environment computed: "env_reward" and "env_component__<k>"
    (tests use this to show that replaying the samples reproduces the in-environment reward)."""
    import jax
    import jax.numpy as jp

    from shared.envs.codesign_env import REWARD_COMPONENT_PREFIX, CoDesignEnv
    from shared.tasks import get_task

    task = get_task(task_name)

    def zero_reward(obs, action, prev_action, dt, metrics):
        return jp.zeros(()), {}

    env = CoDesignEnv.from_design(task, task.design_space.default, reward_fn or zero_reward)
    dt = env.dt

    def rollout(rng):
        rng_reset, rng_act = jax.random.split(rng)
        state = jax.vmap(env.reset)(jax.random.split(rng_reset, n_envs))

        def body(state, key):
            action = jax.random.uniform(key, (n_envs, env.action_size), minval=-1.0, maxval=1.0)
            nxt = jax.vmap(env.step)(state, action)
            metrics = jax.vmap(lambda p, s, a: task.metrics(p, s, a, dt))(state.pipeline_state, nxt.pipeline_state,
                                                                             action)
            components = {k[len(REWARD_COMPONENT_PREFIX):]: v for k, v in nxt.metrics.items()
                          if k.startswith(REWARD_COMPONENT_PREFIX)}
            return nxt, (nxt.obs, action, state.info["prev_action"], metrics, nxt.done, nxt.reward, components)

        _, out = jax.lax.scan(body, state, jax.random.split(rng_act, n_steps))
        return out

    obs, action, prev_action, metrics, done, env_reward, env_components = jax.device_get(
        jax.jit(rollout)(jax.random.PRNGKey(seed)))
    done = np.asarray(done) > 0.5
    dead_before = (np.cumsum(done, axis=0) - done) > 0  # an earlier step of this env terminated
    finite = np.isfinite(obs).all(-1) & np.isfinite(action).all(-1) & np.isfinite(prev_action).all(-1)
    for value in metrics.values():
        v = np.asarray(value)
        finite &= np.isfinite(v.reshape(v.shape[0], v.shape[1], -1)).all(-1)
    arrays = {"obs": np.asarray(obs, np.float32), "action": np.asarray(action, np.float32),
              "prev_action": np.asarray(prev_action, np.float32), "valid": ~dead_before & finite,
              "dt": np.asarray(float(dt), np.float32)}
    arrays.update({METRIC_PREFIX + k: np.asarray(v) for k, v in metrics.items()})
    if reward_fn is not None:
        arrays["env_reward"] = np.asarray(env_reward)
        arrays.update({f"env_component__{k}": np.asarray(v) for k, v in env_components.items()})
    return arrays


def save_trajectory(arrays: dict[str, np.ndarray], path: Path) -> None:
    """Write atomically: readers see the whole file or none."""
    tmp = path.with_name(f".{path.name}.{np.random.default_rng().integers(1 << 30)}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    tmp.replace(path)


def main() -> int:
    request = json.loads(sys.stdin.read())
    arrays = generate(request["task"], int(request["envs"]), int(request["steps"]), int(request["seed"]))
    if not arrays["valid"].any():
        print("the reference rollout has no valid sample", file=sys.stderr)
        return 3
    save_trajectory(arrays, Path(request["out"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
