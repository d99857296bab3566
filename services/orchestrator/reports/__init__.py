"""Reports: a run's or an experiment's figures and tables as self-contained HTML and markdown (`d2c report`)."""

import os

# MuJoCo picks its GL backend when first imported (the replay imports it); reports render headless.
os.environ.setdefault("MUJOCO_GL", "egl")
