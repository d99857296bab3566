"""The reward-agnostic score S and its published 3-D variant (docs/evaluation.md, "What S is").

S = sum over post-step times t = 1..T of the torso's 2-D (x, y) distance from the origin, where
T is the termination step or the episode length (the paper's S = Σ_t d_t). It is a sum over steps,
not a distance: metres × steps, so it grows with how far the robot gets, how early it gets there and
how long the episode lasts. S_3d, what the published code reported (Brax's
`episode_distance_from_origin`), uses the 3-D norm, height included, for every task but the
swimmer, where it is 2-D too. A candidate's S is the mean over its stochastic evaluation episodes,
reported with their (population) standard deviation.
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


def near_untrained(s: float | None, s_std: float | None, s_untrained: float | None) -> bool | None:
    """Whether a trained policy's S is within noise of its untrained policy's: S - S_untrained is at most one
    episode-to-episode standard deviation of S (so also when training made it worse). None when either S is
    unknown. S_untrained is the first point of the training curve, the policy evaluated before any update."""
    if s is None or s_untrained is None:
        return None
    values = (s, s_untrained, s_std or 0.0)
    if not all(np.isfinite(v) for v in values):
        return None
    return bool(s - s_untrained <= max(float(s_std or 0.0), 0.0))


# The one sentence every report and summary closes with (docs/evaluation.md, "What S is", says it at length).
S_DEFINITION = ("S (the paper's score, what ranks candidates) = Σ over the episode's steps of the torso's 2-D distance "
                "from the origin, ‖(x_t, y_t)‖: a sum over steps (metres × steps), not a distance; shown as the "
                "mean ± standard deviation over the stochastic evaluation episodes. S_3d uses the 3-D norm (the "
                "published code's). '≈ untrained': S exceeds the untrained policy's S (the training curve's first "
                "point) by at most one standard deviation, so training did not help beyond noise.")
