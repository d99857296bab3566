"""Rollout videos: a real MuJoCo episode of a task's design, rendered offscreen and encoded, then decoded again
(PyAV) to check what a player would show: the frame count, the size, the duration."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from services.trainer_worker import artifacts
from services.trainer_worker.rollout_video import (
    THUMBNAIL,
    VIDEO,
    VIDEO_STATUS,
    read_status,
    render_candidate_video,
)
from shared.tasks import get_task
from shared.video import read_video


def _episode_folder(tmp_path, task_name: str = "hopper", steps: int = 40, seed: int = 0, counted_steps=None):
    """A candidate folder as the trainers leave it (design.xml + rollout.npz), from a real simulation of the
    task's stock design under random controls (qpos after reset and after each step)."""
    import mujoco

    task = get_task(task_name)
    xml = task.design_space.to_xml(task.design_space.default)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(seed)
    qpos = [data.qpos.copy()]
    for _ in range(steps):
        data.ctrl[:] = rng.uniform(-1, 1, model.nu)
        for _ in range(4):
            mujoco.mj_step(model, data)
        qpos.append(data.qpos.copy())
    counted = np.zeros(steps + 1, bool)
    counted[: (steps if counted_steps is None else counted_steps) + 1] = True
    folder = tmp_path / "candidate"
    folder.mkdir()
    (folder / artifacts.DESIGN).write_text(xml)
    np.savez_compressed(folder / artifacts.ROLLOUT, qpos=np.asarray(qpos, np.float32), counted=counted,
                        dt=np.float64(model.opt.timestep * 4), task=np.str_(task_name),
                        episode_length=np.int64(int(counted.sum()) - 1))
    return folder, model


def test_a_rollout_becomes_an_mp4_whose_frames_and_size_a_player_reads_back(tmp_path):
    folder, model = _episode_folder(tmp_path, steps=40)
    status = render_candidate_video(folder, width=160, height=120)
    assert status.ok, status.error
    frames, width, height, seconds = read_video(folder / VIDEO)
    assert (frames, width, height) == (41, 160, 120)  # reset + 40 steps, one frame each
    dt = model.opt.timestep * 4
    assert status.fps == pytest.approx(1 / dt, rel=1e-3)
    assert seconds == pytest.approx(41 * dt, rel=0.05)  # real time: frames / fps
    stored = json.loads((folder / VIDEO_STATUS).read_text())
    assert stored["ok"] is True and stored["frames"] == 41 and stored["episode_steps"] == 40
    assert read_status(folder) == status
    with Image.open(folder / THUMBNAIL) as thumb:  # the looping thumbnail: animated WebP, smaller
        assert thumb.format == "WEBP" and thumb.is_animated and thumb.n_frames == 41
        assert thumb.size == (160, 120) and thumb.info.get("loop") == 0
    # The frames show the robot moving: the first and last differ.
    import av

    with av.open(str(folder / VIDEO)) as container:
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert np.abs(decoded[0].astype(int) - decoded[-1].astype(int)).mean() > 1.0


def test_a_long_episode_is_sampled_down_and_keeps_its_speed(tmp_path):
    folder, model = _episode_folder(tmp_path, steps=119)
    status = render_candidate_video(folder, width=64, height=48, max_frames=50)
    assert status.ok, status.error
    frames, width, height, seconds = read_video(folder / VIDEO)
    assert (frames, width, height) == (40, 64, 48)  # 120 rows, every 3rd
    assert seconds == pytest.approx(120 * model.opt.timestep * 4, rel=0.05)


def test_only_the_counted_part_of_the_episode_is_shown(tmp_path):
    folder, _ = _episode_folder(tmp_path, steps=30, counted_steps=10)  # terminated after step 10
    status = render_candidate_video(folder, width=64, height=48)
    assert status.ok and status.frames == 11 and status.episode_steps == 10
    assert read_video(folder / VIDEO)[0] == 11


def test_a_rollout_of_another_design_is_recorded_as_a_failure_not_raised(tmp_path):
    folder, _ = _episode_folder(tmp_path, steps=5)
    swimmer = get_task("swimmer")
    (folder / artifacts.DESIGN).write_text(swimmer.design_space.to_xml(swimmer.design_space.default))
    status = render_candidate_video(folder, width=64, height=48)
    assert not status.ok and "nq" in status.error and "another design" in status.error
    assert not (folder / VIDEO).exists()
    assert read_status(folder).error == status.error


def test_a_folder_without_a_rollout_says_which_file_is_missing(tmp_path):
    folder = tmp_path / "untrained"
    folder.mkdir()
    status = render_candidate_video(folder)
    assert not status.ok and "rollout.npz" in status.error and "design.xml" in status.error
    assert read_status(folder) == status


def test_d2c_render_rollout_writes_the_files_where_asked(tmp_path, capsys):
    from cli.main import main

    folder, _ = _episode_folder(tmp_path, steps=12)
    out = tmp_path / "out"
    assert main(["render-rollout", "--artifact-dir", str(folder), "--out", str(out), "--width", "64",
                 "--height", "48"]) == 0
    printed = capsys.readouterr().out
    assert f"video: {out / VIDEO} (13 frames, 64x48" in printed
    assert read_video(out / VIDEO)[:3] == (13, 64, 48)
    assert not (folder / VIDEO).exists()  # the artifact folder is only read
    assert main(["render-rollout", "--artifact-dir", str(folder), "--width", "8"]) == 1
    assert "--width 8 is out of range: it must be between 16 and 4096 pixels" in capsys.readouterr().err
    assert main(["render-rollout", "--run", "run-x"]) == 1
    assert "--run needs --candidate" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["render-rollout", "--artifact-dir", str(empty)]) == 2
    assert "no rollout.npz or design.xml" in capsys.readouterr().err
