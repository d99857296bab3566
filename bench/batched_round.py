"""Batched training benchmarks (docs/batched-training.md). Each command prints one JSON object.

round        a 16-candidate round (designs x rewards; --task ant by default, PPO, or hopper/walker2d,
             SAC) trained by the batched trainer at the paper's budget on one device: wall-clock,
             compile, env steps/s (SAC: also gradient steps/s), and the ratio of its throughput to
             raw MJX stepping of the same worlds (width x num_envs, measured in the same run), beside
             the sequential reference trainer (train_candidate) for a few candidates, extrapolated
             per candidate.
parity       K = 1 batched against the reference trainer on Default/Default, several seeds: S of
             each, means, and Welch's t-test (same distribution expected, not the same numbers).
consistency  a K-candidate batch, then some of its candidates again alone: with the round's program
             (width K, padded: bitwise equal expected) and, with --true-k1, a width-1 program
             (another program: equal only in distribution).
recompile    three rounds: new designs and seeds (no compile expected), then new reward code of the
             same slot count (one compile); then a fresh process (persistent cache: a load, no compile).

Budgets are flags, so a tiny version checks that everything runs within minutes first:

    python bench/batched_round.py round --timesteps 200000 --reference 1
    python bench/batched_round.py round                      # the paper's 8M steps x 16
    python bench/batched_round.py parity --seeds 0,1,2,3,4 --timesteps 2000000
    python bench/batched_round.py consistency --candidates 16 --check 2 --timesteps 500000
    python bench/batched_round.py recompile --timesteps 100000
    python bench/batched_round.py round --profile smoke --candidates 3 --reference 3 --raw-steps 64   # a CPU
    python bench/batched_round.py round --task hopper --reference 2           # SAC: 16 hoppers x 400k steps
    python bench/batched_round.py parity --task hopper --seeds 0,1,2,3,4
    python bench/batched_round.py consistency --task hopper --check 2 --true-k1
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


# ---- set-up ------------------------------------------------------------------------------------------
def _budget_overrides(args) -> dict:
    overrides = {}
    for name in ("num_timesteps", "num_evals", "eval_episodes", "episode_length", "num_envs"):
        value = getattr(args, name, None)
        if value is not None:
            overrides[name] = value
    for item in getattr(args, "override", None) or []:
        key, _, value = item.partition("=")
        overrides[key] = json.loads(value)
    return overrides


def _designs(task, count: int) -> list[list[float]]:
    """`count` valid designs: the stock body, the published best, and points on the line through them."""
    ds = task.design_space
    a, b = list(ds.default), list(task.published_best)
    out: list[list[float]] = []
    ts = [0.0, 1.0, 0.5, 0.25, 0.75, 0.125, 0.375, 0.625, 0.875, 1.125, 0.0625, 0.1875, 0.3125, 0.4375,
          0.5625, 0.6875, 0.8125, 0.9375, 1.0625, 1.1875]
    for t in ts:
        p = [round(x + t * (y - x), 5) for x, y in zip(a, b, strict=True)]
        if not ds.validate(p) and p not in out:
            out.append(p)
        if len(out) == count:
            return out
    raise SystemExit(f"could not make {count} valid {task.name} designs (made {len(out)}); ask for fewer")


def _reward_sources(task, count: int) -> list[str]:
    """The stock and the paper reward programs (shipped), then checked variants of the stock one."""
    from importlib import resources

    folder = resources.files("shared.rewards.programs")
    sources = [task.stock_reward_source(), folder.joinpath(f"{task.name}_paper.py").read_text()]
    weight = 1.5
    while len(sources) < count:
        sources.append(_stock_variant(task, weight))
        weight += 0.5
    return sources[:count]


def _stock_variant(task, ctrl_weight: float) -> str:
    """The task's stock reward with another control-cost weight: new reward *code* for recompile checks
    (every stock program ends with the same `reward = forward + healthy - ctrl` line)."""
    stock = task.stock_reward_source()
    variant = stock.replace("reward = forward + healthy - ctrl", f"reward = forward + healthy - {ctrl_weight!r} * ctrl")
    if variant == stock:
        raise SystemExit(f"cannot derive a reward variant for {task.name}; its stock program changed")
    return variant


PROFILE = "paper"  # set from --profile
PHYSICS = "reference"  # set from --physics


def _jobs(task, designs, rewards, seeds, overrides, root: Path, prefix: str):
    from services.trainer_worker.hyperparams import Budget
    from services.trainer_worker.job import TrainingJob

    jobs = []
    for i, (d, r, s) in enumerate(zip(designs, rewards, seeds, strict=True)):
        jobs.append(TrainingJob(candidate_id=f"{prefix}{i:02d}", task=task.name, params=d, reward_source=r, seed=s,
                                budget=Budget(profile=PROFILE, overrides=overrides), physics=PHYSICS,
                                artifact_dir=str(root / f"{prefix}{i:02d}")))
    return jobs


def _round_jobs(task, candidates: int, n_rewards: int, overrides, root: Path, prefix="c", seed0=0):
    n_designs = math.ceil(candidates / n_rewards)
    designs, rewards = _designs(task, n_designs), _reward_sources(task, n_rewards)
    pairs = [(d, r) for d in designs for r in rewards][:candidates]
    return _jobs(task, [p[0] for p in pairs], [p[1] for p in pairs], list(range(seed0, seed0 + candidates)),
                 overrides, root, prefix)


def _header() -> dict:
    import jax

    device = jax.devices()[0]
    return {"device": str(device.device_kind), "platform": device.platform, "jax": jax.__version__,
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}


def _emit(obj: dict, path: str | None) -> None:
    text = json.dumps(obj, indent=1, default=float)
    if path:
        Path(path).write_text(text + "\n")
    print(text, flush=True)


# ---- raw stepping ---------------------------------------------------------------------------------------
def raw_stepping(task, xmls: list[str], sources: list[str], num_envs: int, steps: int, seed: int = 0) -> dict:
    """jit(vmap over candidates of vmap over envs of env.step) in a lax.scan, random actions: the env
    steps/s of the trainer's own environment (traced designs, dispatched rewards) on the same worlds."""
    import jax
    import jax.numpy as jp

    from services.trainer_worker.batched.candidate_env import candidate_env, template_env
    from services.trainer_worker.batched.reward_dispatch import RewardTable, slot_of
    from services.trainer_worker.batched.stacking import stack_designs
    from shared.rewards.compile import compile_reward

    template = template_env(task.name, PHYSICS)
    stacked = stack_designs(xmls, template.sys)
    table = RewardTable(task, [slot_of(s, compile_reward(s)) for s in sources])
    index = jp.asarray([table.index(slot_of(s, None).sha256) for s in sources], dtype=jp.int32)
    width = len(xmls)

    def one(sys, init_q, idx, key):
        env = candidate_env(template, sys, init_q, table.dispatcher(idx))
        reset_key, key = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(reset_key, num_envs))

        def body(states, k):
            actions = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return jax.vmap(env.step)(states, actions), ()

        states, _ = jax.lax.scan(body, states, jax.random.split(key, steps))
        return jp.sum(states.reward) + jp.sum(states.pipeline_state.q)

    keys = jax.random.split(jax.random.PRNGKey(seed), width)
    start = time.perf_counter()
    compiled = jax.jit(jax.vmap(one)).lower(stacked.sys, stacked.init_q, index, keys).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(stacked.sys, stacked.init_q, index, keys))  # warm-up
    start = time.perf_counter()
    jax.block_until_ready(compiled(stacked.sys, stacked.init_q, index, keys))
    run_s = time.perf_counter() - start
    env_steps = width * num_envs * steps
    return {"worlds": width * num_envs, "steps": steps, "compile_s": compile_s, "run_s": run_s,
            "env_steps": env_steps, "env_steps_per_s": env_steps / run_s,
            "physics_steps_per_s": env_steps * task.physics.n_frames / run_s}


# ---- commands --------------------------------------------------------------------------------------------
def cmd_round(args) -> dict:
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.batched.runner import PROGRAM_NAMES, BatchRun, TrainingDiverged, run_batch
    from services.trainer_worker.training import configure_compilation_cache, train_candidate
    from shared.tasks import get_task

    task = get_task(args.task)
    root = Path(args.out or tempfile.mkdtemp(prefix="d2c-batched-round-"))
    configure_compilation_cache(args.cache_dir)
    overrides = _budget_overrides(args)
    jobs = _round_jobs(task, args.candidates, args.rewards, overrides, root / "batched")
    hp = jobs[0].hyperparams()
    width = args.width or len(jobs)
    program_name = PROGRAM_NAMES[hp.algorithm]
    report = {**_header(), "command": "round", "algorithm": hp.algorithm, "task": task.name, "candidates": len(jobs), "width": width,
              "rewards": args.rewards, "hyperparameters": hp.model_dump(), "out": str(root)}

    if args.raw_steps > 0:
        chunk = jobs[:width] + [jobs[0]] * (width - len(jobs[:width]))
        xmls = [task.design_space.to_xml(j.params, j.physics) for j in chunk]
        report["raw"] = raw_stepping(task, xmls, [j.reward_source for j in chunk], hp.num_envs, args.raw_steps)

    started = time.perf_counter()
    diverged: dict[str, str] = {}
    with CompileCounter() as counter:
        try:
            run = run_batch(jobs, width=width, resume=False, eval_batch=args.eval_batch,
                            replay_limit_bytes=args.replay_limit_bytes)
        except TrainingDiverged as exc:  # the round's cost still counts; diverged candidates have no S
            diverged = exc.diverged
            run = BatchRun(results=exc.results, calls=exc.calls)
    wall = time.perf_counter() - started
    scored = [r for r in run.results if r is not None]
    per_candidate = hp.expected_env_steps()
    points = hp.num_evals
    eval_steps = (points + 2) * hp.eval_episodes * hp.episode_length  # curve points + stochastic + deterministic
    run_s = sum(c.run_s for c in run.calls)
    trained_worlds = sum(c.width for c in run.calls)  # padding included: padded slots compute too
    batched = {
        "wall_s": wall, "compile_s": sum(c.compile_s for c in run.calls), "run_s": run_s,
        "program_calls": len(run.calls), "compiles": counter.compiles(program_name),
        "cache_loads": counter.cache_loads(program_name),
        "env_steps_per_candidate": per_candidate, "env_steps": per_candidate * len(jobs),
        "train_env_steps_per_s": per_candidate * trained_worlds / run_s,
        "eval_env_steps_per_candidate": eval_steps,
        "total_env_steps_per_s": (per_candidate + eval_steps) * trained_worlds / run_s,
        "S": [None if r is None else r.s for r in run.results],
        "S_3d": [None if r is None else r.s_3d for r in run.results],
        "S_mean": sum(r.s for r in scored) / len(scored) if scored else None, "diverged": diverged,
    }
    if hp.algorithm == "sac":  # SAC is update-bound: grad_updates_per_step minibatches per actor step
        from services.trainer_worker.batched.sac import replay_buffer_bytes

        actor_steps = (per_candidate - hp.prefill_env_steps) // (hp.num_envs * hp.action_repeat)
        batched["gradient_steps_per_candidate"] = actor_steps * hp.grad_updates_per_step
        batched["gradient_steps_per_s"] = actor_steps * hp.grad_updates_per_step * trained_worlds / run_s
        batched["replay_bytes_per_candidate"] = replay_buffer_bytes(task.obs_size, task.action_size, hp)
    if "raw" in report:
        raw_sps = report["raw"]["env_steps_per_s"]
        batched["ratio_train_to_raw"] = batched["train_env_steps_per_s"] / raw_sps
        batched["ratio_total_to_raw"] = batched["total_env_steps_per_s"] / raw_sps
    report["batched"] = batched
    if args.json_out:  # the batched figures survive a timeout during the reference candidates
        _emit(report, args.json_out)

    if args.reference > 0:
        rows = []
        for job in jobs[:args.reference]:
            ref_job = job.model_copy(update={"artifact_dir": str(root / "reference" / job.candidate_id)})
            start = time.perf_counter()
            result = train_candidate(ref_job, resume=False)
            rows.append({"candidate_id": job.candidate_id, "wall_s": time.perf_counter() - start,
                         "train_s": result.timing.train_time_s, "S": result.s, "S_batched": next(
                             (r.s for r in scored if r.candidate_id == job.candidate_id), None),
                         "brax_steps_per_s": result.timing.brax_steps_per_second,
                         "env_steps": result.steps.actual})
        mean_wall = sum(r["wall_s"] for r in rows) / len(rows)
        report["reference"] = {"candidates": rows, "per_candidate_wall_s": mean_wall,
                               "extrapolated_round_s": mean_wall * len(jobs),
                               "speedup": mean_wall * len(jobs) / wall}
    report["goals"] = {"round_under_10_min": wall <= 600.0,
                       "ratio_at_least_0_6": batched.get("ratio_train_to_raw", 0.0) >= 0.6}
    return report


def cmd_parity(args) -> dict:
    from services.trainer_worker.batched.runner import train_batch
    from services.trainer_worker.training import configure_compilation_cache, train_candidate
    from shared.tasks import get_task

    task = get_task(args.task)
    root = Path(args.out or tempfile.mkdtemp(prefix="d2c-batched-parity-"))
    configure_compilation_cache(args.cache_dir)
    seeds = [int(s) for s in args.seeds.split(",")]
    overrides = _budget_overrides(args)
    default = list(task.design_space.default)
    jobs = _jobs(task, [default] * len(seeds), [None] * len(seeds), seeds, overrides, root / "batched", "s")
    batched, reference, times = [], [], {"batched_s": 0.0, "reference_s": 0.0}
    for job in jobs:
        start = time.perf_counter()
        batched.append(train_batch([job], width=args.width, resume=False)[0].s)
        times["batched_s"] += time.perf_counter() - start
        start = time.perf_counter()
        ref = job.model_copy(update={"artifact_dir": str(root / "reference" / job.candidate_id)})
        reference.append(train_candidate(ref, resume=False).s)
        times["reference_s"] += time.perf_counter() - start
    welch = None
    if len(seeds) > 1:
        try:
            from scipy import stats
        except ImportError:  # a bare GPU image: the S lists are still reported
            stats = None
        welch = stats.ttest_ind(batched, reference, equal_var=False) if stats is not None else None

    def mean(x):
        return sum(x) / len(x)

    return {**_header(), "command": "parity", "task": task.name, "seeds": seeds,
            "hyperparameters": jobs[0].hyperparams().model_dump(), "S_batched": batched, "S_reference": reference,
            "mean_batched": mean(batched), "mean_reference": mean(reference),
            "relative_difference_of_means": (mean(batched) - mean(reference)) / abs(mean(reference)),
            "welch_t": None if welch is None else float(welch.statistic),
            "welch_p": None if welch is None else float(welch.pvalue), **times, "out": str(root)}


def cmd_consistency(args) -> dict:
    from services.trainer_worker.batched.runner import run_batch, train_batch
    from services.trainer_worker.training import configure_compilation_cache
    from shared.tasks import get_task

    task = get_task(args.task)
    root = Path(args.out or tempfile.mkdtemp(prefix="d2c-batched-consistency-"))
    configure_compilation_cache(args.cache_dir)
    jobs = _round_jobs(task, args.candidates, args.rewards, _budget_overrides(args), root / "batch")
    sources = sorted({j.reward_source for j in jobs})
    start = time.perf_counter()
    full = run_batch(jobs, resume=False)
    rows = [{"candidate_id": r.candidate_id, "S_batch": r.s} for r in full.results]
    report = {**_header(), "command": "consistency", "task": task.name, "candidates": len(jobs),
              "batch_s": time.perf_counter() - start, "hyperparameters": jobs[0].hyperparams().model_dump()}
    for row, job in list(zip(rows, jobs, strict=True))[:args.check]:
        alone = job.model_copy(update={"artifact_dir": str(root / "alone" / job.candidate_id)})
        row["S_alone_same_program"] = train_batch([alone], width=len(jobs), reward_sources=sources, resume=False)[0].s
        row["rel_diff_same_program"] = abs(row["S_alone_same_program"] - row["S_batch"]) / abs(row["S_batch"])
        if args.true_k1:
            k1 = job.model_copy(update={"artifact_dir": str(root / "k1" / job.candidate_id)})
            row["S_width1_program"] = train_batch([k1], width=1, resume=False)[0].s
            row["rel_diff_width1_program"] = abs(row["S_width1_program"] - row["S_batch"]) / abs(row["S_batch"])
    report["rows"] = rows
    checked = [r for r in rows if "rel_diff_same_program" in r]
    report["max_rel_diff_same_program"] = max((r["rel_diff_same_program"] for r in checked), default=None)
    report["within_1e-4"] = all(r["rel_diff_same_program"] <= 1e-4 for r in checked)
    return report


def cmd_recompile(args) -> dict:
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.batched.runner import PROGRAM_NAMES, run_batch
    from services.trainer_worker.training import configure_compilation_cache
    from shared.tasks import get_task

    task = get_task(args.task)
    root = Path(args.out or tempfile.mkdtemp(prefix="d2c-batched-recompile-"))
    cache = configure_compilation_cache(args.cache_dir or str(root / "jax-cache"))
    overrides = _budget_overrides(args)
    n_designs = math.ceil(args.candidates / 2)
    designs = _designs(task, 2 * n_designs)
    first, second = designs[:n_designs], designs[n_designs:]
    stock, paper = _reward_sources(task, 2)
    variant = _stock_variant(task, 1.5)

    def round_jobs(ds, rewards, seed0, prefix):
        pairs = [(d, r) for d in ds for r in rewards][:args.candidates]
        return _jobs(task, [p[0] for p in pairs], [p[1] for p in pairs],
                     list(range(seed0, seed0 + len(pairs))), overrides, root / prefix, prefix)

    rounds = [("round1: designs A, rewards {stock, paper}", round_jobs(first, [stock, paper], 0, "r1")),
              ("round2: designs B, new seeds, same rewards", round_jobs(second, [stock, paper], 100, "r2")),
              ("round3: designs B, new reward code (same slot count)", round_jobs(second, [variant, paper], 200, "r3"))]
    rows = []
    program_name = PROGRAM_NAMES[rounds[0][1][0].hyperparams().algorithm]
    for name, jobs in rounds:
        start = time.perf_counter()
        with CompileCounter() as counter:
            run = run_batch(jobs, resume=False)
        rows.append({"round": name, "wall_s": time.perf_counter() - start, "compiles": counter.compiles(program_name),
                     "cache_loads": counter.cache_loads(program_name), "compile_s": sum(c.compile_s for c in run.calls),
                     "run_s": sum(c.run_s for c in run.calls), "fingerprint": run.calls[0].fingerprint[:16]})
    # A fresh process running round 2's program again: traced and lowered anew, loaded from the cache.
    start = time.perf_counter()
    command = [sys.executable, str(Path(__file__).resolve()), "fresh-round", "--jobs-root", str(root / "r2"),
               "--out", str(root / "fresh"), "--cache-dir", cache]
    proc = subprocess.run(command, capture_output=True, text=True, env=os.environ.copy())
    fresh = {"wall_s": time.perf_counter() - start, "returncode": proc.returncode}
    if proc.returncode == 0:
        fresh.update(json.loads(proc.stdout))
    else:
        fresh["stderr_tail"] = proc.stderr[-2000:]
    rows.append({"round": "round2 again in a fresh process (persistent cache)", **fresh})
    return {**_header(), "command": "recompile", "task": task.name, "candidates": args.candidates,
            "cache_dir": cache, "hyperparameters": rounds[0][1][0].hyperparams().model_dump(), "rounds": rows}


def cmd_fresh_round(args) -> dict:
    """(Internal, run by `recompile` in a new process.) Re-run the jobs stored under --jobs-root (their
    job.json) into --out, counting compilations."""
    jobs_root, out_root, cache_dir = args.jobs_root, args.out, args.cache_dir
    from services.trainer_worker.batched.compile_count import CompileCounter
    from services.trainer_worker.batched.runner import PROGRAM_NAMES, run_batch
    from services.trainer_worker.job import TrainingJob

    jobs = []
    for path in sorted(Path(jobs_root).glob("*/job.json")):
        job = TrainingJob.model_validate_json(path.read_text())
        jobs.append(job.model_copy(update={"artifact_dir": str(Path(out_root) / job.candidate_id)}))
    name = PROGRAM_NAMES[jobs[0].hyperparams().algorithm]
    with CompileCounter() as counter:
        run = run_batch(jobs, resume=False, compilation_cache_dir=cache_dir)
    return {"compiles": counter.compiles(name), "cache_loads": counter.cache_loads(name),
            "compile_s": sum(c.compile_s for c in run.calls), "fingerprint": run.calls[0].fingerprint[:16]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p, candidates: int):
        p.add_argument("--task", default="ant", help="ant, half_cheetah, swimmer (PPO) or hopper, walker2d (SAC)")
        p.add_argument("--profile", default="paper", choices=["paper", "smoke"],
                       help="hyperparameter profile the overrides apply to (smoke: CPU-sized)")
        p.add_argument("--timesteps", dest="num_timesteps", type=int, default=None,
                       help="num_timesteps per candidate (default: the paper's)")
        p.add_argument("--num-evals", dest="num_evals", type=int, default=None)
        p.add_argument("--eval-episodes", dest="eval_episodes", type=int, default=None)
        p.add_argument("--episode-length", dest="episode_length", type=int, default=None)
        p.add_argument("--num-envs", dest="num_envs", type=int, default=None)
        p.add_argument("--override", action="append", default=[], help="FIELD=JSON hyperparameter override")
        p.add_argument("--candidates", type=int, default=candidates)
        p.add_argument("--physics", default="reference", choices=["reference", "fast"], help="physics profile")
        p.add_argument("--rewards", type=int, default=2, help="distinct reward programs (stock, paper, variants)")
        p.add_argument("--out", default=None, help="artifact root (default: a temporary folder)")
        p.add_argument("--cache-dir", default=None, help="persistent JAX compilation cache")
        p.add_argument("--json-out", default=None, help="also write the JSON object here")

    p = sub.add_parser("round")
    common(p, 16)
    p.add_argument("--width", type=int, default=None, help="candidates per program (default: all)")
    p.add_argument("--reference", type=int, default=1, help="candidates trained by train_candidate (0: none)")
    p.add_argument("--raw-steps", type=int, default=500, help="env steps per world of raw stepping (0: skip)")
    p.add_argument("--eval-batch", type=int, default=None, help="evaluation runs at once (default: all)")
    p.add_argument("--replay-limit-bytes", type=int, default=None,
                   help="SAC: replay memory one program may hold (default: $D2C_REPLAY_LIMIT_BYTES or 4 GiB)")
    p = sub.add_parser("parity")
    common(p, 1)
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--width", type=int, default=1)
    p = sub.add_parser("consistency")
    common(p, 16)
    p.add_argument("--check", type=int, default=2, help="candidates re-trained alone")
    p.add_argument("--true-k1", action="store_true", help="also train them with a width-1 program")
    p = sub.add_parser("recompile")
    common(p, 4)
    p = sub.add_parser("fresh-round", help="internal: the fresh process of `recompile`")
    p.add_argument("--jobs-root", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--cache-dir", required=True)
    p.add_argument("--json-out", default=None)
    p.add_argument("--profile", default="paper")
    args = parser.parse_args(argv)
    global PROFILE, PHYSICS
    PROFILE = args.profile
    PHYSICS = getattr(args, "physics", PHYSICS)

    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import shared.quiet_imports  # noqa: F401
    from services.trainer_worker import brax_compat

    brax_compat.install()
    command = {"round": cmd_round, "parity": cmd_parity, "consistency": cmd_consistency,
               "recompile": cmd_recompile, "fresh-round": cmd_fresh_round}[args.command]
    _emit(command(args), args.json_out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
