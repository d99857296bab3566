"""Raw MJX stepping throughput of each task's stock design under physics variants (a GPU probe).

For every task and variant, the trainer's own environment (CoDesignEnv: our observation, metrics,
termination, stock reward) steps N worlds with random actions inside one jitted `lax.scan`; the
figure is env steps/s after a warm-up (compile excluded). Variants:

    reference  the `reference` physics profile (the default; docs/physics.md)
    fast       the `fast` profile
    ref-euler  reference with explicit Euler   (what the integrator alone costs)
    ref-feet   reference with the fast profile's contact set (what the contacts alone cost)

    python bench/physics_probe.py --tasks ant,hopper --worlds 4096,16384 --steps 200 --json-out probe.json

One JSON object per line as each measurement finishes (a timeout keeps what was measured).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

VARIANTS = ("reference", "fast", "ref-euler", "ref-feet")


def variant_xml(task, params, variant: str) -> str:
    from lxml import etree

    if variant in ("reference", "fast"):
        return task.design_space.to_xml(params, variant)
    reference = etree.fromstring(task.design_space.to_xml(params, "reference").encode())
    if variant == "ref-euler":
        reference.find("option").set("integrator", "Euler")
        return etree.tostring(reference).decode()
    # ref-feet: the reference's options with the fast profile's geoms (contact flags)
    fast = etree.fromstring(task.design_space.to_xml(params, "fast").encode())
    fast.replace(fast.find("option"), reference.find("option"))
    return etree.tostring(fast).decode()


def measure(task, xml: str, worlds: int, steps: int) -> dict:
    import jax
    import jax.numpy as jp

    from shared.envs.codesign_env import CoDesignEnv

    env = CoDesignEnv(task, xml)

    def rollout(key):
        reset_key, key = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(reset_key, worlds))

        def body(states, k):
            actions = jax.random.uniform(k, (worlds, env.action_size), minval=-1.0, maxval=1.0)
            return jax.vmap(env.step)(states, actions), ()

        states, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
        return jp.sum(states.reward), jp.sum(jp.isfinite(states.pipeline_state.qpos).all(axis=-1)), \
            jp.mean(states.done)

    key = jax.random.PRNGKey(0)
    start = time.perf_counter()
    compiled = jax.jit(rollout).lower(key).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(key))
    start = time.perf_counter()
    _, finite, done = jax.block_until_ready(compiled(jax.random.PRNGKey(1)))
    run_s = time.perf_counter() - start
    env_steps = worlds * steps
    return {"worlds": worlds, "steps": steps, "compile_s": round(compile_s, 2), "run_s": round(run_s, 3),
            "env_steps_per_s": env_steps / run_s, "physics_steps_per_s": env_steps * task.physics.n_frames / run_s,
            "finite_worlds": int(finite), "done_fraction_last_step": float(done)}


def measure_mujoco(task, xml: str, steps: int) -> dict:
    """CPU MuJoCo, one world, random actions: microseconds per physics step (no JAX)."""
    import mujoco
    import numpy as np

    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    start = time.perf_counter()
    for _ in range(steps):
        data.ctrl[:] = rng.uniform(-1.0, 1.0, model.nu)
        mujoco.mj_step(model, data, nstep=task.physics.n_frames)
    run_s = time.perf_counter() - start
    return {"engine": "mujoco-cpu", "worlds": 1, "steps": steps, "run_s": round(run_s, 3),
            "us_per_physics_step": round(run_s / (steps * task.physics.n_frames) * 1e6, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", default="ant,half_cheetah,hopper,swimmer,walker2d")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--worlds", default="4096")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--json-out", default=None, help="append one JSON line per measurement here")
    parser.add_argument("--mujoco", action="store_true", help="step CPU MuJoCo (one world) instead of MJX")
    args = parser.parse_args(argv)
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax

    import shared.quiet_imports  # noqa: F401
    from shared.tasks import get_task

    device = jax.devices()[0]
    header = {"device": device.device_kind, "platform": device.platform, "jax": jax.__version__,
              "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}
    for name in args.tasks.split(","):
        task = get_task(name)
        for variant in args.variants.split(","):
            for worlds in [1] if args.mujoco else [int(w) for w in args.worlds.split(",")]:
                try:
                    if args.mujoco:
                        xml = variant_xml(task, task.published_best, variant)
                        row = {**header, "task": name, "variant": variant, "design": "published best",
                               **measure_mujoco(task, xml, args.steps)}
                        print(json.dumps(row), flush=True)
                        if args.json_out:
                            with open(args.json_out, "a") as f:
                                f.write(json.dumps(row) + "\n")
                        continue
                    row = {**header, "task": name, "variant": variant, **measure(task, variant_xml(task, task.design_space.default, variant),
                                                                                 worlds, args.steps)}
                except Exception as exc:  # one variant failing (e.g. a model MJX refuses) must not end the probe
                    row = {**header, "task": name, "variant": variant, "worlds": worlds,
                           "error": f"{type(exc).__name__}: {str(exc)[:300]}"}
                line = json.dumps(row)
                print(line, flush=True)
                if args.json_out:
                    with open(args.json_out, "a") as f:
                        f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
