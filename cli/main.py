"""`d2c`: the command line. Each command group lives in its own module with `register(subparsers)`.

Exit codes are stable: 0 success, 1 usage error (bad flags, malformed JSON, unknown task),
2 a rejected input (invalid design, rejected reward program).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

COMMAND_MODULES = ("cli.tasks", "cli.design", "cli.reward", "cli.train", "cli.run", "cli.rollouts", "cli.stats",
                   "cli.serve", "cli.worker", "cli.experiment", "cli.report", "cli.db", "cli.llm_local",
                   "cli.render_rollout")


class UsageError(Exception):
    """A problem with how the command was called; printed as one line, exit 1."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse exits 2 by default; 2 means "rejected input" here
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(1)


def build_parser() -> Parser:
    parser = Parser(prog="d2c", description="Debate2Create: robot co-design by multi-agent LLM debate")
    subparsers = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except UsageError as exc:
        print(f"d2c {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
