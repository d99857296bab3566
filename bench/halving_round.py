"""Successive halving against full training of one round (docs/benchmarks.md, "Successive halving").

For each round seed: the round's candidates (designs x rewards, as bench/batched_round.py makes them)
are trained twice with the segmented batched trainer at one fixed width (one compiled program set for
everything):

- full: every candidate to the whole budget (the paper's schedule);
- halving: every candidate to budget/eta^R, the top ceil(n/eta) by S at that rung onwards to
  budget/eta^(R-1), ..., the survivors to the full budget (continued from their checkpoints), as the
  engine's RoundSteps.halving does.

Reported per seed: total env steps of each schedule and their ratio, the run seconds of the program
calls (compilation apart), the winner of each (argmax full-budget S) and whether it is the same
candidate with the same S. Prints one JSON object; `--json-out FILE` keeps it.

    python bench/halving_round.py --profile smoke --candidates 8 --num-evals 5 --timesteps 4096   # a CPU
    python bench/halving_round.py --candidates 16 --eta 2 --rungs 2 --seeds 0,1,2                 # a GPU, paper
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import batched_round as br  # noqa: E402  (bench/batched_round.py: designs, rewards, jobs, header)


def _sources(jobs) -> list[str]:

    sources = []
    for j in jobs:
        source = j.reward_source if j.reward_source is not None else _stock(j.task)
        if source not in sources:
            sources.append(source)
    return sources


def _stock(task_name: str) -> str:
    from shared.tasks import get_task

    return get_task(task_name).stock_reward_source()


def halving_round(jobs, width: int, eta: int, rungs: int, eval_batch, cache_dir) -> dict:
    from services.trainer_worker.batched.runner import run_batch

    total = jobs[0].hyperparams().num_timesteps
    sources = _sources(jobs)  # the round's reward table in every call: one program set for every rung
    targets = [max(1, total // eta ** (rungs - j)) for j in range(rungs)]
    alive, steps, run_s, compile_s, calls, rung_log = list(jobs), {}, 0.0, 0.0, 0, []
    for target in targets:
        if len(alive) <= 1:
            break
        run = run_batch([j.model_copy(update={"stop_at_steps": target}) for j in alive], width=width,
                        eval_batch=eval_batch, compilation_cache_dir=cache_dir, reward_sources=sources)
        run_s += sum(c.run_s for c in run.calls)
        compile_s += sum(c.compile_s for c in run.calls)
        calls += len(run.calls)
        scored = sorted(zip(alive, run.results, strict=True), key=lambda jr: (-jr[1].s, jr[0].candidate_id))
        keep = max(1, math.ceil(len(alive) / eta))
        for job, partial in scored[keep:]:
            steps[job.candidate_id] = partial.env_steps
        rung_log.append({"steps": target, "trained": len(alive), "continue": keep,
                         "s": {j.candidate_id: r.s for j, r in scored}})
        alive = [job for job, _ in scored[:keep]]
    run = run_batch(alive, width=width, eval_batch=eval_batch, compilation_cache_dir=cache_dir, segmented=True,
                    reward_sources=sources)
    run_s += sum(c.run_s for c in run.calls)
    compile_s += sum(c.compile_s for c in run.calls)
    calls += len(run.calls)
    final = {r.candidate_id: r for r in run.results}
    steps.update({cid: r.steps.actual for cid, r in final.items()})
    winner = max(final.values(), key=lambda r: (r.s, r.candidate_id))
    return {"env_steps": sum(steps.values()), "run_s": run_s, "compile_s": compile_s, "program_calls": calls,
            "winner": winner.candidate_id, "best_s": winner.s, "rungs": rung_log,
            "full_budget": sorted(final)}


def full_round(jobs, width: int, eval_batch, cache_dir) -> dict:
    from services.trainer_worker.batched.runner import run_batch

    run = run_batch(jobs, width=width, eval_batch=eval_batch, compilation_cache_dir=cache_dir, segmented=True,
                    reward_sources=_sources(jobs))
    winner = max(run.results, key=lambda r: (r.s, r.candidate_id))
    return {"env_steps": sum(r.steps.actual for r in run.results), "run_s": sum(c.run_s for c in run.calls),
            "compile_s": sum(c.compile_s for c in run.calls), "program_calls": len(run.calls),
            "winner": winner.candidate_id, "best_s": winner.s,
            "s": {r.candidate_id: r.s for r in run.results}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="ant")
    p.add_argument("--candidates", type=int, default=16)
    p.add_argument("--rewards", type=int, default=2, help="reward programs (stock, paper, variants)")
    p.add_argument("--eta", type=int, default=2)
    p.add_argument("--rungs", type=int, default=2)
    p.add_argument("--seeds", default="0", help="round seeds (the candidates' training seeds start there x 100)")
    p.add_argument("--profile", default="paper", choices=["paper", "smoke"])
    p.add_argument("--timesteps", dest="num_timesteps", type=int)
    p.add_argument("--num-evals", dest="num_evals", type=int)
    p.add_argument("--eval-episodes", dest="eval_episodes", type=int)
    p.add_argument("--episode-length", dest="episode_length", type=int)
    p.add_argument("--num-envs", dest="num_envs", type=int)
    p.add_argument("--override", action="append", metavar="FIELD=JSON")
    p.add_argument("--eval-batch", type=int)
    p.add_argument("--json-out")
    args = p.parse_args(argv)
    br.PROFILE = args.profile
    from shared.tasks import get_task

    task = get_task(args.task)
    overrides = br._budget_overrides(args)
    cache_dir = os.environ.get("D2C_JAX_CACHE_DIR") or tempfile.mkdtemp(prefix="d2c-halving-cache-")
    out = {**br._header(), "bench": "halving_round", "task": task.name, "candidates": args.candidates,
           "eta": args.eta, "rungs": args.rungs, "profile": args.profile, "overrides": overrides, "seeds": []}
    started = time.perf_counter()
    for seed in [int(s) for s in args.seeds.split(",")]:
        with tempfile.TemporaryDirectory(prefix="d2c-halving-") as tmp:
            root = Path(tmp)
            full_jobs, halving_jobs = (br._round_jobs(task, args.candidates, args.rewards, overrides, root / prefix,
                                                      prefix="c", seed0=seed * 100) for prefix in ("full", "halving"))
            full = full_round(full_jobs, args.candidates, args.eval_batch, cache_dir)
            halving = halving_round(halving_jobs, args.candidates, args.eta, args.rungs, args.eval_batch, cache_dir)
        out["seeds"].append({
            "seed": seed, "full": full, "halving": halving,
            "env_steps_ratio": full["env_steps"] / halving["env_steps"],
            "run_s_ratio": full["run_s"] / halving["run_s"] if halving["run_s"] else None,
            "same_winner": full["winner"] == halving["winner"],
            "best_s_full": full["best_s"], "best_s_halving": halving["best_s"],
            "full_rank_of_halving_winner": sorted(full["s"], key=lambda c: -full["s"][c]).index(halving["winner"]) + 1})
    out["wall_s"] = time.perf_counter() - started
    br._emit(out, args.json_out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
