"""`d2c reward check|show-contract`: validate a reward program, print the reward contract.

Exit codes: 0 the program passed every layer, 2 it was rejected, 1 a usage problem (unknown task,
unreadable file); usage problems print one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

TASK_HELP = "ant, half_cheetah, hopper, swimmer or walker2d"


class _Usage(Exception):
    """A usage problem: printed as one line, exit 1."""


def register(subparsers) -> None:
    p = subparsers.add_parser("reward", help="check a reward program or print the reward contract")
    sub = p.add_subparsers(dest="reward_command", required=True, parser_class=type(p))

    c = sub.add_parser("check", help="run every safety layer on FILE: exit 0 if it passes, 2 if rejected")
    c.add_argument("--task", required=True, help=TASK_HELP)
    c.add_argument("file", help="Python source defining compute_reward(obs, action, prev_action, dt, metrics)")
    c.add_argument("--json", action="store_true", help="print the report as one JSON object")
    c.set_defaults(handler=check)

    s = sub.add_parser("show-contract", help="print the contract exactly as the control agent sees it")
    s.add_argument("--task", required=True, help=TASK_HELP)
    s.set_defaults(handler=show_contract)


def _task(name: str):
    from shared.tasks import UnknownTask, get_task

    try:
        return get_task(name)
    except UnknownTask as exc:
        raise _Usage(str(exc)) from None
    except ImportError as exc:
        raise _Usage(f"task {name!r} is not available: {exc}") from None


def _read(path: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise _Usage(f"cannot read {path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise _Usage(f"cannot read {path}: {exc.strerror or exc}") from None


def _usage_guard(fn):
    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except _Usage as exc:
            print(f"d2c reward {args.reward_command}: {exc}", file=sys.stderr)
            return 1

    run.__name__ = fn.__name__
    run.__doc__ = fn.__doc__
    return run


@_usage_guard
def check(args: argparse.Namespace) -> int:
    """Run parse, static and dry-run layers; print the report; 0 passed, 2 rejected."""
    task = _task(args.task)
    source = _read(args.file)
    from shared.rewards.check import check_source

    report = check_source(source, task)
    if args.json:
        sys.stdout.write(json.dumps(report.model_dump(mode="json"), allow_nan=False, default=str) + "\n")
    elif report.ok:
        samples = report.details.get("samples")
        extra = f" ({samples} rollout samples, reward mean {report.details['reward']['mean']:.4g})" if samples else ""
        print(f"{args.file}: passed every check for {task.name}{extra}")
    else:
        print(report.feedback_text())
    return 0 if report.complete else 2


@_usage_guard
def show_contract(args: argparse.Namespace) -> int:
    """Print the contract text the engine's prompt embeds."""
    from shared.rewards.contract import contract_text

    sys.stdout.write(contract_text(_task(args.task)))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (`python -m cli.reward ...`) until the command is wired into `d2c`."""
    parser = argparse.ArgumentParser(prog="d2c")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.handler(args))


if __name__ == "__main__":
    raise SystemExit(main())
