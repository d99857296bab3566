"""Videos of a trained robot: an evaluation rollout (qpos per policy step) replayed in MuJoCo and rendered
offscreen, encoded as H.264 mp4 (PyAV, FFmpeg's libx264) and a small looping animated WebP (Pillow).

The rollout holds only joint positions, so each frame is `mj_forward` at that qpos: what the simulator
showed, without re-simulating. The camera follows the robot's centre of mass from the task's render angle.
A long episode is sampled down to at most `max_frames` frames; the video plays in real time (its fps is
frames per simulated second), so a thousand-step episode and a smoke one look alike in speed.
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from shared.render import RENDER_LOCK, RenderError, make_renderer  # noqa: E402
from shared.tasks.base import Task  # noqa: E402


@dataclass(frozen=True)
class RolloutFrames:
    frames: np.ndarray  # (n, height, width, 3) uint8
    fps: float  # frames per second of simulated time
    steps: int  # policy steps of the episode the frames sample


def _even(n: int) -> int:
    return max(2, n - n % 2)  # H.264 (yuv420p) needs even sides


def render_rollout(task: Task, xml: str, qpos: np.ndarray, dt: float, *, width: int = 320, height: int = 240,
                   max_frames: int = 300) -> RolloutFrames:
    """Frames of the episode `qpos` (steps+1, nq) of the design `xml`, each `dt` simulated seconds apart."""
    import mujoco

    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or len(qpos) == 0:
        raise ValueError(f"rollout qpos has shape {qpos.shape}; expected (steps + 1, nq) with at least one row")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"rollout dt = {dt!r}; it must be a positive number of seconds")
    if max_frames < 1:
        raise ValueError(f"max_frames = {max_frames}; it must be at least 1")
    width, height = _even(width), _even(height)
    model = mujoco.MjModel.from_xml_string(xml)
    if qpos.shape[1] != model.nq:
        raise ValueError(f"rollout qpos has {qpos.shape[1]} coordinates per step but the design has nq = {model.nq}: "
                         "the rollout belongs to another design")
    model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
    model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    data = mujoco.MjData(model)
    stride = max(1, math.ceil(len(qpos) / max_frames))
    rows = qpos[::stride]
    robot = list(range(1, model.nbody))

    def centre(q: np.ndarray) -> np.ndarray:
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        return data.xipos[robot].mean(axis=0).copy()

    first = centre(rows[0])
    extent = float(np.max(np.linalg.norm(data.xipos[robot] - first, axis=1))) + 0.3
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance = max(1.2, 3.2 * extent)
    camera.azimuth = task.render_azimuth
    camera.elevation = task.render_elevation
    out = np.empty((len(rows), height, width, 3), dtype=np.uint8)
    with RENDER_LOCK:
        renderer = make_renderer(model, width, height)
        try:
            for i, q in enumerate(rows):
                camera.lookat[:] = centre(q)
                renderer.update_scene(data, camera=camera)
                # Shadows and reflections cost 3-4x per frame in software GL (llvmpipe); a video needs neither.
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
                out[i] = renderer.render()
        finally:
            renderer.close()
    return RolloutFrames(frames=out, fps=1.0 / (dt * stride), steps=len(qpos) - 1)


def write_mp4(frames: np.ndarray, fps: float, path: str | Path) -> Path:
    """H.264 (yuv420p, what every browser plays) in an mp4 with the index first (it plays while loading).
    FFmpeg moves the index by rewriting the file, so this writes a file, not a buffer."""
    from fractions import Fraction

    import av

    path = Path(path)
    rate = Fraction(fps).limit_denominator(1000)
    with av.open(str(path), mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
        stream = container.add_stream("libx264", rate=rate)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "28", "preset": "veryfast"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def encode_thumbnail(frames: np.ndarray, fps: float, *, width: int = 160, max_frames: int = 60) -> bytes:
    """A small looping animated WebP: at most `max_frames` frames, `width` pixels wide, same playing speed."""
    from PIL import Image

    stride = max(1, math.ceil(len(frames) / max_frames))
    picked = frames[::stride]
    height = max(1, round(frames.shape[1] * width / frames.shape[2]))
    images = [Image.fromarray(f).resize((width, height), Image.Resampling.LANCZOS) for f in picked]
    duration = max(20, round(1000.0 * stride / fps))  # ms per frame
    buffer = io.BytesIO()
    images[0].save(buffer, format="WEBP", save_all=True, append_images=images[1:], duration=duration, loop=0,
                   quality=70, method=4)
    return buffer.getvalue()


def read_video(path: str | Path) -> tuple[int, int, int, float]:
    """(frames, width, height, seconds) of a video file, decoded with PyAV: what a player would show."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        count, size = 0, (0, 0)
        for frame in container.decode(stream):
            count += 1
            size = (frame.width, frame.height)
        seconds = float(stream.duration * stream.time_base) if stream.duration else 0.0
    return count, size[0], size[1], seconds


__all__ = ["RenderError", "RolloutFrames", "encode_thumbnail", "read_video", "render_rollout", "write_mp4"]
