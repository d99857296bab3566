"""`d2c design validate|xml|render`: check a parameter vector, print its MJCF, draw it."""

from __future__ import annotations

import sys
from pathlib import Path

from cli.args import parse_params, print_json, task_arg
from cli.main import UsageError
from shared.physics import PHYSICS_HELP


def register(subparsers) -> None:
    p = subparsers.add_parser("design", help="validate, render or print a design")
    sub = p.add_subparsers(dest="design_command", required=True, parser_class=type(p))

    def common(q):
        q.add_argument("--task", required=True, help="ant, half_cheetah, hopper, swimmer or walker2d")
        q.add_argument("--params", required=True, help="JSON list of the task's parameters, e.g. '[0.25, ...]'")

    v = sub.add_parser("validate", help="exit 0 if valid, 2 if not")
    common(v)
    v.add_argument("--json", action="store_true", help="print {valid, errors} as one JSON object")
    v.add_argument("--physics", default="reference", help="the profile the stability screen simulates: " + PHYSICS_HELP)
    v.set_defaults(handler=validate)

    x = sub.add_parser("xml", help="print the design's MuJoCo XML")
    common(x)
    x.add_argument("-o", "--output", help="write to FILE instead of stdout")
    x.add_argument("--physics", default="reference", help=PHYSICS_HELP)
    x.set_defaults(handler=xml)

    r = sub.add_parser("render", help="draw the design at its initial pose as PNG")
    common(r)
    r.add_argument("-o", "--output", required=True, help="PNG file to write")
    r.add_argument("--width", type=int, default=640)
    r.add_argument("--height", type=int, default=480)
    r.set_defaults(handler=render)


def _report_invalid(task, issues) -> int:
    for issue in issues:
        print(f"invalid {task.name} design: {issue.message} [rule {issue.rule}]", file=sys.stderr)
    return 2


def _physics(name: str) -> str:
    from shared.physics import UnknownPhysics, check_physics

    try:
        return check_physics(name)
    except UnknownPhysics as exc:
        raise UsageError(f"--physics: {exc}") from None


def _floats(params: list[object]) -> list[float]:
    """A validated vector as floats (validation guarantees finite numbers)."""
    return [float(v) for v in params]  # type: ignore[arg-type]


def validate(args) -> int:
    from shared.stability import validate_design

    task = task_arg(args.task)
    physics = _physics(args.physics)
    issues = validate_design(task, parse_params(args.params), physics)  # the rules, then the stability screen
    if args.json:
        print_json({"valid": not issues, "errors": [i.model_dump() for i in issues]})
    elif not issues:
        print(f"valid {task.name} design")
    else:
        _report_invalid(task, issues)
    return 2 if issues else 0


def xml(args) -> int:
    task = task_arg(args.task)
    params = parse_params(args.params)
    issues = task.design_space.validate(params)
    if issues:
        return _report_invalid(task, issues)
    text = task.design_space.to_xml(_floats(params), _physics(args.physics))
    if args.output:
        Path(args.output).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def render(args) -> int:
    task = task_arg(args.task)
    params = parse_params(args.params)
    issues = task.design_space.validate(params)
    if issues:
        return _report_invalid(task, issues)
    from shared.render import RenderError, render_design, save_png

    try:
        path = save_png(render_design(task, _floats(params), args.width, args.height), args.output)
    except RenderError as exc:
        print(f"d2c design render: {exc}", file=sys.stderr)
        return 1
    print(path)
    return 0
