"""The reward-agnostic score S and its published 3-D variant.

S = sum over post-step times t = 1..T of the torso's 2-D (x, y) distance from the origin, where
T is the termination step or the episode length (the paper's definition). S_3d, what the
published code reported (Brax's `episode_distance_from_origin`), uses the 3-D norm, height
included, for every task but the swimmer, where it is 2-D too.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel


class EpisodeScore(BaseModel):
    s: float
    s_3d: float
    length: int


def score_trajectory(torso_positions: np.ndarray, done: np.ndarray | None = None,
                     include_height: bool = True) -> EpisodeScore:
    """Score one episode from the torso positions after each step (shape (T, 3)).

    `done[t]` marks termination after step t; steps after the first termination do not count,
    the terminating step does.
    """
    pos = np.asarray(torso_positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"torso_positions must have shape (T, 3), got {pos.shape}")
    length = len(pos)
    if done is not None:
        hits = np.flatnonzero(np.asarray(done, dtype=bool))
        if hits.size:
            length = int(hits[0]) + 1
    counted = pos[:length]
    s = float(np.linalg.norm(counted[:, :2], axis=1).sum())
    s_3d = float(np.linalg.norm(counted if include_height else counted[:, :2], axis=1).sum())
    return EpisodeScore(s=s, s_3d=s_3d, length=length)
