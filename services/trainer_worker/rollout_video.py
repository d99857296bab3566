"""A candidate's evaluation rollout (rollout.npz + design.xml of its artifact folder) as rollout.mp4 and a looping
rollout.webp thumbnail, with video.json saying how it went (docs/training.md, "Videos").

Rendering comes after training and never fails a candidate: every error ends up in video.json
(`ok: false` and the reason) and `render_candidate_video` returns it instead of raising. The orchestrator
calls it once per trained candidate (`D2C_RENDER_VIDEOS`); `d2c render-rollout` calls it for any stored one.
"""

from __future__ import annotations

import time
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from services.trainer_worker import artifacts

VIDEO = "rollout.mp4"
THUMBNAIL = "rollout.webp"
VIDEO_STATUS = "video.json"


class VideoStatus(BaseModel):
    """video.json: the rendered video of one candidate's deterministic evaluation episode, or why there is none."""

    model_config = ConfigDict(extra="forbid")

    ok: bool
    error: str | None = None
    video: str | None = None  # file names inside the artifact folder
    thumbnail: str | None = None
    frames: int = 0
    width: int = 0
    height: int = 0
    fps: float = 0.0
    episode_steps: int = 0  # policy steps of the episode (frames sample them when the episode is long)
    render_s: float = 0.0
    encode_s: float = 0.0


def read_status(artifact_dir: str | Path) -> VideoStatus | None:
    """The candidate's video.json, or None when no video was attempted (or the file is unreadable)."""
    try:
        return VideoStatus.model_validate_json((Path(artifact_dir) / VIDEO_STATUS).read_text())
    except (OSError, ValueError):
        return None


def render_candidate_video(artifact_dir: str | Path, *, out_dir: str | Path | None = None, width: int = 320,
                           height: int = 240, max_frames: int = 200, thumbnail_width: int = 160) -> VideoStatus:
    """Render the folder's rollout to rollout.mp4 + rollout.webp and write video.json, in `out_dir` (default: the
    artifact folder itself); never raises for a bad rollout or a missing GL backend (the status says why)."""
    directory = Path(artifact_dir)
    out = Path(out_dir) if out_dir is not None else directory
    try:
        status = _render(directory, out, width, height, max_frames, thumbnail_width)
    except Exception as exc:  # noqa: BLE001 - a video is an extra: any failure is recorded, none is raised
        status = VideoStatus(ok=False, error=f"{type(exc).__name__}: {exc}")
    if out.is_dir():
        try:
            artifacts.atomic_write_text(out / VIDEO_STATUS, status.model_dump_json(indent=1))
        except OSError as exc:
            status = status.model_copy(update={"ok": False, "error": f"video.json cannot be written: {exc}"})
    return status


def _render(directory: Path, out: Path, width: int, height: int, max_frames: int,
            thumbnail_width: int) -> VideoStatus:
    import numpy as np

    from shared.tasks import get_task
    from shared.video import encode_thumbnail, render_rollout, write_mp4

    if not directory.is_dir():
        return VideoStatus(ok=False, error=f"artifact folder {str(directory)!r} does not exist")
    missing = [n for n in (artifacts.ROLLOUT, artifacts.DESIGN) if not (directory / n).is_file()]
    if missing:
        return VideoStatus(ok=False, error=f"no {' or '.join(missing)} in {str(directory)!r}: the candidate was "
                                            "not trained to the end, or its trainer writes no rollout")
    with np.load(directory / artifacts.ROLLOUT) as rollout:
        qpos, counted = rollout["qpos"], rollout["counted"].astype(bool)
        dt, task_name = float(rollout["dt"]), str(rollout["task"])
    # The episode as counted (reset and every step until termination, the terminating one included).
    episode = qpos[counted] if counted.any() else qpos[:1]
    started = time.perf_counter()
    frames = render_rollout(get_task(task_name), (directory / artifacts.DESIGN).read_text(), episode, dt,
                            width=width, height=height, max_frames=max_frames)
    rendered = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    video_tmp = out / f".{VIDEO}.render{artifacts.TMP_SUFFIX}"  # cleaned by artifacts.prepare
    try:
        write_mp4(frames.frames, frames.fps, video_tmp)
        video_tmp.replace(out / VIDEO)
    finally:
        video_tmp.unlink(missing_ok=True)
    artifacts.atomic_write_bytes(out / THUMBNAIL,
                                 encode_thumbnail(frames.frames, frames.fps, width=thumbnail_width))
    n, h, w = frames.frames.shape[:3]
    return VideoStatus(ok=True, video=VIDEO, thumbnail=THUMBNAIL, frames=int(n), width=int(w), height=int(h),
                       fps=round(frames.fps, 4), episode_steps=frames.steps, render_s=round(rendered - started, 3),
                       encode_s=round(time.perf_counter() - rendered, 3))

