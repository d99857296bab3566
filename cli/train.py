"""`d2c train`: train and evaluate one candidate (task, design, reward) into an artifact directory.

Exit codes: 0 trained (or "reused": --out already holds this very job's result), 1 usage error (flags,
unreadable files, impossible overrides, an --out that holds another job's files without --force),
2 rejected input (invalid design or XML, rejected reward): nothing trained.
Progress (phase, steps, steps/s) goes to stderr; `--json` prints one JSON object on stdout.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cli.args import parse_params, print_json, task_arg
from cli.main import UsageError
from cli.progress_view import TrainingView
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
    p.add_argument("--force", action="store_true",
                   help="train into a non-empty --out that holds another job's files (they are overwritten)")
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


def _job_differences(stored, job) -> list[str]:
    """What differs between the job whose files are in a folder and the one asked for, field by field."""
    import hashlib

    def digest(text: str | None) -> str:
        return "stock" if text is None else hashlib.sha256(text.encode()).hexdigest()[:12]

    pairs = {"task": (stored.task, job.task), "seed": (stored.seed, job.seed),
             "budget": (stored.budget.profile, job.budget.profile),
             "overrides": (dict(stored.budget.overrides), dict(job.budget.overrides)),
             "params": (stored.params, job.params), "xml": (digest(stored.xml) if stored.xml else None,
                                                            digest(job.xml) if job.xml else None),
             "reward": (digest(stored.reward_source), digest(job.reward_source)),
             "id": (stored.candidate_id, job.candidate_id)}
    return [f"{name} {old!r} (asked: {new!r})" for name, (old, new) in pairs.items() if old != new]


def other_job_in(folder: Path, job) -> str | None:
    """Why `folder` may not take `job` without --force: it holds another job's result or files (None: it is
    missing, empty, or holds this very job, complete or not)."""
    from services.trainer_worker import artifacts
    from services.trainer_worker.job import TrainingJob

    if not folder.is_dir():
        return None
    entries = sorted(p.name for p in folder.iterdir())
    if not entries:
        return None
    try:
        stored = TrainingJob.model_validate_json((folder / artifacts.JOB).read_text())
    except FileNotFoundError:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        return f"files of no d2c training ({shown})"
    except ValueError:
        return f"a {artifacts.JOB} that is not a readable training job"
    if stored.fingerprint() == job.fingerprint():
        return None
    differences = _job_differences(stored, job) or ["its hyperparameters"]
    kind = "the result" if (folder / artifacts.RESULT).is_file() else "the unfinished files"
    return f"{kind} of another job: {'; '.join(differences)}"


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

    from services.trainer_worker import artifacts

    done = None if args.no_resume else artifacts.completed_result(args.out, job.fingerprint())
    if done is not None:  # the same job's result is already there: say so, train nothing
        if not args.json:
            print(f"d2c train: reused: {args.out}/ already holds this job's result (trained {done.created_at}, "
                  f"{done.timing.wall_time_s:.0f} s wall then); --no-resume retrains it", file=sys.stderr)
        return _report(args, done, reused=True)
    if not args.force:
        why = other_job_in(Path(args.out), job)
        if why is not None:
            raise UsageError(f"--out {args.out}: the folder is not empty and holds {why}; give another --out, or "
                             "--force to overwrite it")

    from services.trainer_worker.errors import CandidateRejected
    from services.trainer_worker.training import train_candidate

    label = f"{job.candidate_id} {args.budget}"
    view = TrainingView()
    try:
        result = train_candidate(job, progress=lambda event: view.event(event, label),
                                 resume=not args.no_resume, compilation_cache_dir=args.cache_dir)
    except CandidateRejected as exc:
        print(f"d2c train: rejected {exc.part}: {exc.message}", file=sys.stderr)
        if args.json:
            print_json({"status": "rejected", "part": exc.part, "error": exc.message, "issues": exc.issues})
        return 2
    finally:
        view.close()
    return _report(args, result, reused=False)


def _report(args, result, *, reused: bool) -> int:
    if args.json:
        print_json({"status": "ok", "reused": reused, "artifact_dir": str(Path(args.out)),
                    "result": result.model_dump(mode="json")})
    else:
        det = result.evaluation["deterministic"]
        print(f"{result.task} {result.algorithm.upper()} seed {result.seed}: S = {result.s:.1f} ± {result.s_std:.1f}  "
              f"S_3d = {result.s_3d:.1f}  (stochastic, {result.evaluation['stochastic'].episodes} episodes); "
              f"deterministic S = {det.s:.1f}")
        print(f"steps: requested {result.steps.requested:,}, taken {result.steps.actual:,}; "
              f"{result.timing.wall_time_s:.0f} s wall; artifacts in {args.out}/")
    return 0
