"""`d2c train`: train and evaluate one candidate (task, design, reward) into an artifact directory.

Exit codes: 0 trained (or already complete in --out), 1 usage error (flags, unreadable files,
impossible overrides), 2 rejected input (invalid design or XML, rejected reward): nothing trained.
Progress (phase, steps, steps/s) goes to stderr; `--json` prints one JSON object on stdout.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from cli.args import parse_params, print_json, task_arg
from cli.main import UsageError
from shared.physics import PHYSICS_HELP


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train and evaluate one candidate (PPO/SAC, paper or smoke budget)")
    p.add_argument("--task", required=True, help="ant, half_cheetah, hopper, swimmer or walker2d")
    design = p.add_mutually_exclusive_group()
    design.add_argument("--params", help="JSON list of the task's parameters (default: the stock-equivalent design)")
    design.add_argument("--xml", help="MJCF file of the task's topology instead of --params")
    p.add_argument("--reward", help="reward program file (default: the task's stock reward); non-shipped programs "
                                    "are checked by shared.rewards before anything runs")
    p.add_argument("--budget", choices=("smoke", "paper"), default="paper",
                   help="paper: the paper's hyperparameter table; smoke: tiny (seconds of training on a CPU)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one hyperparameter (JSON value), e.g. --set num_timesteps=4096; repeatable")
    p.add_argument("--seed", type=int, default=0, help="training and evaluation seed (recorded)")
    p.add_argument("--physics", default="reference", help=PHYSICS_HELP)
    p.add_argument("--out", required=True, help="artifact directory (result.json is written last)")
    p.add_argument("--id", help="candidate id (default: <task>-seed<N>)")
    p.add_argument("--cache-dir", help="persistent JAX compilation cache (default: $D2C_JAX_CACHE_DIR or "
                                       "~/.cache/d2c/jax-compilation)")
    p.add_argument("--no-resume", action="store_true", help="retrain even if --out already holds this job's result")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(handler=run)


def _overrides(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--set expects FIELD=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise UsageError(f"--set {name}: value {text!r} is not JSON (numbers, true/false, null)") from None
        if isinstance(value, list | dict | str):
            raise UsageError(f"--set {name}: value must be a number, true/false or null, got {text!r}")
        out[name.strip()] = value
    return out


def _read(path: str, flag: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot read it ({exc.strerror or exc})") from None


class ProgressBar:
    """One line on stderr: redrawn in place on a terminal, one line per event otherwise."""

    WIDTH = 24

    def __init__(self, label: str, stream=None):
        self.label, self.stream = label, stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.started = time.perf_counter()

    def __call__(self, event) -> None:
        total = max(event.total_steps, 1)
        done = min(event.steps / total, 1.0)
        filled = int(round(done * self.WIDTH))
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        rate = f"{event.steps_per_second:,.0f} steps/s" if event.steps_per_second else "- steps/s"
        line = (f"{self.label} {event.phase:<10} [{bar}] {event.steps:>9,}/{event.total_steps:,} steps  {rate}  "
                f"{time.perf_counter() - self.started:6.1f} s")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if event.phase == "done" else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def run(args) -> int:
    task = task_arg(args.task)
    params = parse_params(args.params) if args.params else (None if args.xml else list(task.design_space.default))
    if args.params:
        issues = task.design_space.validate(params)  # type: ignore[arg-type]
        if issues:  # a list with bad items is a rejected design (exit 2), as the trainer would reject it
            print(f"d2c train: rejected design: {'; '.join(f'{i.message} [rule {i.rule}]' for i in issues)}",
                  file=sys.stderr)
            if args.json:
                print_json({"status": "rejected", "part": "design", "error": issues[0].message,
                            "issues": [i.model_dump() for i in issues]})
            return 2
        params = [float(v) for v in params]  # type: ignore[union-attr, arg-type]
    xml = _read(args.xml, "--xml") if args.xml else None
    reward = _read(args.reward, "--reward") if args.reward else None

    from pydantic import ValidationError

    from services.trainer_worker.hyperparams import Budget, HyperparamsError, resolve
    from services.trainer_worker.job import TrainingJob

    budget = Budget(profile=args.budget, overrides=_overrides(args.set))
    try:
        resolve(task.name, budget)
    except HyperparamsError as exc:
        raise UsageError(str(exc)) from None
    try:
        job = TrainingJob(candidate_id=args.id or f"{task.name}-seed{args.seed}", task=task.name, params=params,
                          xml=xml, reward_source=reward, budget=budget, seed=args.seed, artifact_dir=args.out,
                          physics=args.physics)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise UsageError(f"{'.'.join(str(p) for p in first['loc']) or 'job'}: {first['msg']}") from None

    from services.trainer_worker.errors import CandidateRejected
    from services.trainer_worker.training import train_candidate

    try:
        result = train_candidate(job, progress=ProgressBar(f"[{job.candidate_id} {args.budget}]"),
                                 resume=not args.no_resume, compilation_cache_dir=args.cache_dir)
    except CandidateRejected as exc:
        print(f"d2c train: rejected {exc.part}: {exc.message}", file=sys.stderr)
        if args.json:
            print_json({"status": "rejected", "part": exc.part, "error": exc.message, "issues": exc.issues})
        return 2
    if args.json:
        print_json({"status": "ok", "artifact_dir": str(Path(args.out)), "result": result.model_dump(mode="json")})
    else:
        det = result.evaluation["deterministic"]
        print(f"{result.task} {result.algorithm.upper()} seed {result.seed}: S = {result.s:.1f} ± {result.s_std:.1f}  "
              f"S_3d = {result.s_3d:.1f}  (stochastic, {result.evaluation['stochastic'].episodes} episodes); "
              f"deterministic S = {det.s:.1f}")
        print(f"steps: requested {result.steps.requested:,}, taken {result.steps.actual:,}; "
              f"{result.timing.wall_time_s:.0f} s wall; artifacts in {args.out}/")
    return 0
