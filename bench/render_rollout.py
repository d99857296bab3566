"""What a rollout video costs: render an episode of each task's stock design (a real MuJoCo simulation under
random controls, as long as `--steps`) at the video size, encode it as mp4 and WebP, and print one JSON line per
task with the per-frame render time, the encode times and the file sizes.

    python bench/render_rollout.py --tasks swimmer,ant --steps 64 --width 320 --height 240
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def episode(task_name: str, steps: int, seed: int = 0):
    import mujoco
    import numpy as np

    from shared.tasks import get_task

    task = get_task(task_name)
    xml = task.design_space.to_xml(task.design_space.default)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(seed)
    qpos = [data.qpos.copy()]
    for _ in range(steps):
        data.ctrl[:] = rng.uniform(-1, 1, model.nu)
        for _ in range(5):
            mujoco.mj_step(model, data)
        qpos.append(data.qpos.copy())
    return task, xml, np.asarray(qpos), model.opt.timestep * 5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="swimmer,ant,hopper")
    parser.add_argument("--steps", type=int, default=64, help="policy steps of the episode (smoke: 64)")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--max-frames", type=int, default=200)
    args = parser.parse_args()
    from shared.video import encode_thumbnail, render_rollout, write_mp4

    for name in args.tasks.split(","):
        task, xml, qpos, dt = episode(name, args.steps)
        started = time.perf_counter()
        frames = render_rollout(task, xml, qpos, dt, width=args.width, height=args.height, max_frames=args.max_frames)
        rendered = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            mp4 = write_mp4(frames.frames, frames.fps, Path(tmp) / "v.mp4").stat().st_size
        encoded = time.perf_counter()
        webp = len(encode_thumbnail(frames.frames, frames.fps))
        thumbed = time.perf_counter()
        n = len(frames.frames)
        print(json.dumps({"task": name, "frames": n, "size": f"{args.width}x{args.height}",
                          "render_s": round(rendered - started, 3),
                          "render_ms_per_frame": round(1000 * (rendered - started) / n, 1),
                          "mp4_encode_s": round(encoded - rendered, 3), "mp4_bytes": mp4,
                          "webp_encode_s": round(thumbed - encoded, 3), "webp_bytes": webp,
                          "mujoco_gl": os.environ.get("MUJOCO_GL"), "machine": platform.machine(),
                          "cpus": os.cpu_count(), "load_average": [round(x, 1) for x in os.getloadavg()]}))


if __name__ == "__main__":
    main()
