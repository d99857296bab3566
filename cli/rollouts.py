"""`d2c rollouts`: every task's stock-equivalent design rolled out under a random policy (CPU, no LLM, no database).

For every task: build the stock-equivalent design, validate it, write its MJCF and a picture, roll
it out in MJX with its stock reward under a random policy, and print S and S_3d. (`make demo` is
a real co-design search instead; this command was `d2c demo` before.)
"""

from __future__ import annotations

import time
from pathlib import Path

from cli.args import print_json
from shared.physics import PHYSICS_HELP


def register(subparsers) -> None:
    p = subparsers.add_parser("rollouts", help="roll every task's stock design out under a random policy (CPU, "
                                               "no LLM keys, no services)")
    p.add_argument("--out", default="rollouts-out", help="output folder")
    p.add_argument("--physics", default="reference", help=PHYSICS_HELP)
    p.add_argument("--tasks", default="ant,half_cheetah,hopper,swimmer,walker2d", help="comma-separated tasks")
    p.add_argument("--steps", type=int, default=200, help="rollout steps per episode")
    p.add_argument("--envs", type=int, default=8, help="episodes per task")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=run)


def run(args) -> int:
    from cli.args import task_arg
    from shared.envs import CoDesignEnv
    from shared.envs.rollout import random_policy, rollout
    from shared.render import RenderError, render_design, save_png

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in [n.strip() for n in args.tasks.split(",") if n.strip()]:
        task = task_arg(name)
        params = task.design_space.default
        started = time.perf_counter()
        (out / f"{name}.xml").write_text(task.design_space.to_xml(params, args.physics))
        try:
            picture = str(save_png(render_design(task, params), out / f"{name}.png"))
        except RenderError as exc:
            picture = f"(not rendered: {exc})"
        env = CoDesignEnv.from_design(task, params, physics=args.physics)
        summary = rollout(env, random_policy(env.action_size), steps=args.steps, n_envs=args.envs)
        rows.append({"task": name, **summary.model_dump(), "seconds": time.perf_counter() - started,
                     "picture": picture})
        if not args.json:
            print(f"{name:>12}: S = {summary.s:9.1f} ± {summary.s_std:7.1f}   S_3d = {summary.s_3d:9.1f}   "
                  f"return = {summary.episode_return:8.1f}   length = {summary.episode_length:5.1f}   "
                  f"({rows[-1]['seconds']:.0f} s)", flush=True)
    if args.json:
        print_json({"rows": rows})
    else:
        print(f"\nrandom policy, stock reward, {args.envs} episodes of at most {args.steps} steps per task; "
              f"designs and pictures in {out}/")
    return 0
