"""What the robustness evaluation costs next to training (issue #20: keep it <= 20 % of training time).

Trains `--candidates` candidates of one task (the stock design, seeds 0..n-1) with the batched trainer,
the robustness evaluation on (services/trainer_worker/robustness.py), and prints one JSON line per
candidate and a summary: the candidate's training time (the program call's compile + run, what
TimingInfo.train_time_s records), the robustness evaluation's time, its compilation share, and the
ratio. The first candidate pays the evaluation program's compilation; the later ones reuse it (one
program per task and budget), which is what a run's candidates see after its first.

    python bench/robustness_cost.py --task swimmer --budget smoke --candidates 3
    python bench/robustness_cost.py --task ant --budget paper --candidates 2      # on a GPU host
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="swimmer")
    p.add_argument("--budget", default="smoke", choices=["smoke", "paper"])
    p.add_argument("--candidates", type=int, default=3)
    p.add_argument("--profile", default="default", help="perturbation profile (shared/robustness.py)")
    p.add_argument("--out", help="artifact folder (default: a temporary one)")
    args = p.parse_args(argv)

    import jax

    from services.trainer_worker.batched.runner import run_batch
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob
    from shared.tasks import get_task

    task = get_task(args.task)
    root = Path(args.out or tempfile.mkdtemp(prefix="robustness-bench-"))
    rows = []
    # One candidate per program call, as a run's rounds meet the evaluation: the first pays its compilation.
    for i in range(args.candidates):
        job = TrainingJob(candidate_id=f"c{i}", task=args.task, params=list(task.design_space.default),
                          budget=Budget(profile=args.budget), seed=i, artifact_dir=str(root / f"c{i}"),
                          robustness=args.profile)
        start = time.perf_counter()
        (result,) = run_batch([job]).results
        wall = time.perf_counter() - start
        r, t = result.robustness, result.timing
        row = {"candidate": i, "task": args.task, "budget": args.budget, "profile": r.profile, "models": r.models,
               "episodes": r.episodes, "train_time_s": round(t.train_time_s, 2),
               "train_compile_s": round(t.compile_s or 0.0, 2), "robust_eval_s": round(r.eval_time_s, 2),
               "robust_compile_s": round(r.compile_s, 2), "ratio": round(r.eval_time_s / t.train_time_s, 4),
               "ratio_without_compiles": round((r.eval_time_s - r.compile_s) /
                                               max(t.train_time_s - (t.compile_s or 0.0), 1e-9), 4),
               "s": round(result.s, 2), "s_p10": round(r.s_p10, 2), "robustness": r.robustness, "wall_s": round(wall, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    later = rows[1:] or rows
    print(json.dumps({"summary": True, "device": jax.devices()[0].device_kind, "host": platform.node(),
                      "jax": jax.__version__, "date": time.strftime("%Y-%m-%d", time.gmtime()),
                      "first_ratio": rows[0]["ratio"],
                      "later_ratio_mean": round(sum(r["ratio"] for r in later) / len(later), 4)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
