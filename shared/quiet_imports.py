"""Import MJX and Brax without their start-up noise, in one place.

mujoco.mjx prints "Failed to import warp: ..." and "Failed to import mujoco_warp: ..." to stdout when
the optional Warp backend is absent (we never use it: MJX's JAX implementation is ours), which would
corrupt `--json` output and alarms newcomers; Brax warns on every import that its physics pipelines
are unmaintained (we only use its MJX pipeline and `brax.training`). Every module that imports MJX
or Brax imports this module first; the lines are dropped, anything else MJX prints goes to stderr.
"""

from __future__ import annotations

import contextlib
import io
import sys
import warnings

warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not actively being maintained")

# Printed by mujoco/mjx/warp/__init__.py when `import warp` fails (mujoco-mjx 3.x).
WARP_NOISE = ("Failed to import warp", "Failed to import mujoco_warp")

if "mujoco.mjx" not in sys.modules:
    _captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(_captured):
            import mujoco.mjx  # noqa: F401
    finally:
        _rest = [line for line in _captured.getvalue().splitlines() if not line.startswith(WARP_NOISE)]
        if _rest:
            print("\n".join(_rest), file=sys.stderr)
