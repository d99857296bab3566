"""Default/Default (stock design, stock reward) for each task at a budget, one candidate per task.

Prints one JSON line per task (S, S_3d, wall-clock, env steps/s, device) and writes them to
--out/default_runs.json. Compare S_3d with the paper's Default row (the published code's metric):
Ant 14886, HalfCheetah 21251, Hopper 4183, Swimmer 926, Walker2D 9596.

    python bench/train_default.py --tasks ant,swimmer --budget paper --out /tmp/bench
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import time
from pathlib import Path

PAPER_DEFAULT_S3D = {"ant": 14886, "half_cheetah": 21251, "hopper": 4183, "swimmer": 926, "walker2d": 9596}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", default="ant,half_cheetah,hopper,swimmer,walker2d")
    parser.add_argument("--budget", default="paper", choices=["paper", "smoke"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--override", action="append", default=[], help="FIELD=VALUE hyperparameter override")
    parser.add_argument("--out", default="bench-out")
    args = parser.parse_args(argv)

    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax

    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob
    from services.trainer_worker.training import train_candidate

    overrides = {}
    for item in args.override:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in [t for t in args.tasks.split(",") if t]:
        from shared.tasks import get_task

        params = list(get_task(task).design_space.default)
        job = TrainingJob(candidate_id=f"default-{task}-s{args.seed}", task=task, params=params,
                          budget=Budget(profile=args.budget, overrides=overrides), seed=args.seed,
                          artifact_dir=str(out / f"default-{task}-s{args.seed}"))
        started = time.perf_counter()
        result = train_candidate(job, resume=False)
        row = {
            "task": task, "budget": args.budget, "seed": args.seed, "S": result.s, "S_std": result.s_std,
            "S_3d": result.s_3d, "S_3d_std": result.s_3d_std,
            "S_deterministic": result.evaluation["deterministic"].s,
            "paper_default_S_3d": PAPER_DEFAULT_S3D[task],
            "S_3d_vs_paper": result.s_3d / PAPER_DEFAULT_S3D[task],
            "env_steps": result.steps.actual, "wall_s": time.perf_counter() - started,
            "train_s": result.timing.train_time_s, "steps_per_s": result.timing.steps_per_second,
            "episode_length": result.evaluation["stochastic"].episode_length,
            "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
            "date": dt.date.today().isoformat(),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        (out / "default_runs.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
