"""Checkpoints of segmented training (batched/segments.py): the whole carried state round-trips bit for bit,
only the last two segments are kept, and a checkpoint of another job or shape is never loaded."""

from __future__ import annotations

import numpy as np
import pytest

from services.trainer_worker.batched import segments
from services.trainer_worker.batched.segmented import stop_epoch


def _tree():
    rng = np.random.default_rng(0)
    return {"state": {"params": [rng.standard_normal((3, 4)).astype(np.float32), np.arange(5, dtype=np.uint32)],
                      "epoch": np.int32(2)},
            "curve": [rng.standard_normal(7).astype(np.float32) for _ in range(3)],
            "losses": [np.float32(0.5), np.float32(0.25)]}


def _like(tree):
    import jax

    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), tree)


def test_a_checkpoint_round_trips_bit_for_bit(tmp_path):
    tree = _tree()
    path = segments.write_checkpoint(tmp_path, 2, "fp", tree)
    assert path == tmp_path / "checkpoints" / "segment_0002.msgpack" and path.stat().st_size > 0
    back = segments.read_checkpoint(tmp_path, 2, "fp", _like(tree))
    assert back["state"]["params"][0].tobytes() == tree["state"]["params"][0].tobytes()
    assert back["state"]["params"][1].dtype == np.uint32 and back["state"]["params"][1].tolist() == [0, 1, 2, 3, 4]
    assert int(back["state"]["epoch"]) == 2 and len(back["curve"]) == 3
    assert all(a.tobytes() == b.tobytes() for a, b in zip(back["curve"], tree["curve"], strict=True))


def test_only_the_last_two_segments_are_kept(tmp_path):
    for s in (1, 2, 3, 4):
        segments.write_checkpoint(tmp_path, s, "fp", _tree())
    assert segments.saved_segments(tmp_path) == [3, 4]
    segments.clear_checkpoints(tmp_path)
    assert segments.saved_segments(tmp_path) == []


def test_a_checkpoint_of_another_job_shape_or_segment_is_not_loaded(tmp_path):
    tree = _tree()
    segments.write_checkpoint(tmp_path, 1, "fp", tree)
    assert segments.read_checkpoint(tmp_path, 1, "other", _like(tree)) is None  # another job's fingerprint
    bigger = {**tree, "curve": [*tree["curve"], tree["curve"][0]]}
    assert segments.read_checkpoint(tmp_path, 1, "fp", _like(bigger)) is None  # another structure
    wrong = {**tree, "losses": [np.float64(0.5), np.float32(0.25)]}
    assert segments.read_checkpoint(tmp_path, 1, "fp", _like(wrong)) is None  # another dtype
    assert segments.read_checkpoint(tmp_path, 2, "fp", _like(tree)) is None  # no such segment
    segments.checkpoint_path(tmp_path, 1).write_bytes(b"\x00garbage")
    assert segments.read_checkpoint(tmp_path, 1, "fp", _like(tree)) is None  # torn or foreign file


def test_a_step_target_stops_at_the_next_evaluation_boundary():
    steps = [0, 1024, 2048, 3072, 4096]
    assert stop_epoch(steps, None) == 4
    assert stop_epoch(steps, 1024) == 1 and stop_epoch(steps, 1025) == 2 and stop_epoch(steps, 1) == 1
    assert stop_epoch(steps, 10**9) == 4


@pytest.mark.parametrize("bad", ["segment_x.msgpack", "notes.txt"])
def test_foreign_files_in_the_checkpoint_folder_are_ignored(tmp_path, bad):
    segments.write_checkpoint(tmp_path, 1, "fp", _tree())
    (tmp_path / "checkpoints" / bad).write_text("x")
    assert segments.saved_segments(tmp_path) == [1]
