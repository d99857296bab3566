"""Import MJX and Brax without their start-up noise.

mujoco.mjx prints "Failed to import warp" to stdout when the optional Warp backend is absent,
which would corrupt `--json` output; Brax warns on every import that its physics pipelines are
unmaintained (we only use its MJX pipeline and `brax.training`).
"""

from __future__ import annotations

import contextlib
import sys
import warnings

warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not actively being maintained")

with contextlib.redirect_stdout(sys.stderr):
    import mujoco.mjx  # noqa: F401
