"""Brax environments for co-design candidates."""

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
from shared.envs.codesign_env import REWARD_COMPONENT_PREFIX, SCORE_2D, SCORE_3D, CoDesignEnv

__all__ = ["CoDesignEnv", "REWARD_COMPONENT_PREFIX", "SCORE_2D", "SCORE_3D"]
