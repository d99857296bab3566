"""The dry-run child: `python -m shared.rewards.dry_run_child REPORT_PATH`, the request as JSON on stdin.

Started by `shared.rewards.dry_run` in a fresh session with a minimal environment; the parent sets the
resource limits before it writes the request, so no program code runs before them. The child writes
one `CheckReport` as JSON to REPORT_PATH and exits 0; anything else (a crash, `os._exit`, a signal)
is reported by the parent. SIGUSR1 prints the Python stack (faulthandler) so the parent can point a
timeout or an out-of-memory kill at the user's line.
"""

from __future__ import annotations

import faulthandler
import json
import signal
import sys
from pathlib import Path


def _write(report_path: Path, report) -> None:
    tmp = report_path.with_suffix(".tmp")
    tmp.write_text(report.model_dump_json())
    tmp.replace(report_path)


def main(argv: list[str]) -> int:
    report_path = Path(argv[1])
    request = json.loads(sys.stdin.buffer.read())  # arrives only after the parent has set the limits
    faulthandler.enable(all_threads=False)
    faulthandler.register(signal.SIGUSR1, all_threads=False)

    import jax

    jax.config.update("jax_traceback_filtering", "off")
    from shared.rewards.contract import ContractShapes
    from shared.rewards.limits import CheckLimits
    from shared.rewards.report import Kind, Stage, failure
    from shared.rewards.trace import dry_checks, exception_report
    from shared.rewards.trajectory import load_trajectory

    try:
        shapes = ContractShapes(**request["shapes"])
        limits = CheckLimits(**request["limits"])
        trajectory = load_trajectory(Path(request["trajectory"]))
        source, filename = request["source"], request["filename"]
    except Exception as exc:  # noqa: BLE001 - the harness, not the program, failed
        _write(report_path, failure(Stage.DRY_RUN, Kind.INTERNAL_ERROR,
                                    f"the dry-run child could not start: {type(exc).__name__}: {exc}"))
        return 0
    try:
        report = dry_checks(source, filename, shapes, limits, trajectory)
    except BaseException as exc:  # noqa: BLE001 - SystemExit/KeyboardInterrupt raised by the program too
        report = exception_report(exc, source, filename, shapes)
    _write(report_path, report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
