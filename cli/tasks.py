"""`d2c tasks`: the tasks with their parameter schemas and defaults."""

from __future__ import annotations

from cli.args import print_json


def register(subparsers) -> None:
    p = subparsers.add_parser("tasks", help="list the tasks, their design parameters and defaults")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=run)


def run(args) -> int:
    from shared.tasks import all_tasks

    tasks = all_tasks()
    if args.json:
        print_json({"tasks": [t.summary() for t in tasks]})
        return 0
    for t in tasks:
        print(f"{t.name} — {t.title}: {t.description}")
        print(f"  {t.design_space.size} parameters; physics {t.physics.n_frames} x {t.physics.timestep} s; "
              f"episode {t.episode_length} steps; obs {t.obs_size}, actions {t.action_size}")
        for p, d in zip(t.design_space.parameters, t.design_space.default, strict=True):
            print(f"  {p.name:>4} = {d:<8g} [{p.low:g}, {p.high:g}] {p.unit:<3} {p.meaning}")
        print()
    return 0
