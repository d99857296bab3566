"""Pictures of a design at its initial pose (MuJoCo offscreen rendering, headless).

MuJoCo picks its OpenGL backend from MUJOCO_GL when it is first imported; we default to EGL,
which works headless with Mesa (libegl1) and on NVIDIA machines. Set MUJOCO_GL=osmesa to use
OSMesa (libosmesa6) instead.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from shared.tasks.base import Task  # noqa: E402


class RenderError(RuntimeError):
    pass


# One OpenGL context at a time in a process (the API's pictures and videos render from request threads).
RENDER_LOCK = threading.RLock()


def make_renderer(model, width: int, height: int):
    """mujoco.Renderer for `model`, or RenderError naming the backend and what to install."""
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # the GL backend is missing or broken
        raise RenderError(
            f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {exc}. Install Mesa's "
            "EGL (apt-get install libegl1 libgl1-mesa-dri) or set MUJOCO_GL=osmesa with libosmesa6") from exc


def render_design(task: Task, params: Sequence[float], width: int = 640, height: int = 480) -> np.ndarray:
    """RGB image (height, width, 3) of the design resting at its initial pose."""
    import mujoco

    xml = task.design_space.to_xml(params)
    model = mujoco.MjModel.from_xml_string(xml)
    model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
    model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    robot = [b for b in range(1, model.nbody)]
    center = data.xipos[robot].mean(axis=0)
    extent = float(np.max(np.linalg.norm(data.xipos[robot] - center, axis=1))) + 0.3
    camera.lookat[:] = center
    camera.distance = max(1.2, 3.2 * extent)
    camera.azimuth = task.render_azimuth
    camera.elevation = task.render_elevation
    with RENDER_LOCK:
        renderer = make_renderer(model, width, height)
        try:
            renderer.update_scene(data, camera=camera)
            return renderer.render().copy()
        finally:
            renderer.close()


def save_png(image: np.ndarray, path: str | Path) -> Path:
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")
    return path
