"""The CLI's training progress view (cli/progress_view.py): plain lines when piped, rich bars on a terminal."""

from __future__ import annotations

import io
import time

from cli.progress_view import TrainingView


def test_piped_output_is_plain_lines_with_a_ticking_compile_and_eta():
    out = io.StringIO()
    view = TrainingView(out, tty=False, heartbeat_s=0.4)
    view.update("c0", phase="compiling", steps=0, total_steps=2048, label="r1 c0")
    time.sleep(1.6)  # a long compile: heartbeat lines, with the time it has taken so far
    view.update("c0", phase="training", steps=0, total_steps=2048, cache_hit=True, label="r1 c0")
    view.update("c0", phase="training", steps=1024, total_steps=2048, steps_per_second=512.0)
    c0 = view._candidates["c0"]
    assert view.status(c0, c0.phase_started + 3.0).startswith("training   1,024/2,048 steps 512 steps/s ETA 2 s (3 s)")
    view.update("c0", phase="writing", steps=2048, total_steps=2048, steps_per_second=512.0)
    view.update("c0", phase="done", steps=2048, total_steps=2048)
    # the next candidate of the same budget, in a program that reports no steps until it returns: ETA from c0's
    view.update("c1", phase="training", steps=0, total_steps=2048, cache_hit=False)
    c1 = view._candidates["c1"]
    assert "ETA ≈ " in view.status(c1, c1.phase_started) and "compiled" in view.status(c1, c1.phase_started)
    view.close()

    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    compiling = [line for line in lines if line.startswith("[r1 c0] compiling")]
    assert len(compiling) >= 2  # the first line, then at least one heartbeat while the compile lasted
    assert compiling[-1].split()[4] == "s" and int(compiling[-1].split()[3]) >= 1  # "compiling  1 s": it ticked
    assert any(line.startswith("[r1 c0] training   0/2,048 steps") and "cache hit" in line for line in lines)
    assert lines[-2].startswith("[r1 c0] done       2,048/2,048 steps 512 steps/s cache hit")
    assert lines[-1].startswith("[c1] training   0/2,048 steps") and lines[-1].count("compiled") == 1


def test_a_terminal_gets_progress_bars_and_caller_lines_above_them():
    out = io.StringIO()
    view = TrainingView(out, tty=True)
    view.update("c0", phase="compiling", steps=0, total_steps=2048, label="r1 c0")
    view.say("round 1: training 1 candidate")
    view.update("c0", phase="done", steps=2048, total_steps=2048, steps_per_second=800.0, cache_hit=True)
    view.close()
    text = out.getvalue()
    assert "round 1: training 1 candidate" in text
    assert "r1 c0" in text and "━" in text and "done       2,048/2,048 steps 800 steps/s cache hit" in text


def test_the_wait_for_the_trainer_ticks_until_the_first_candidate_event():
    out = io.StringIO()
    view = TrainingView(out, tty=False, heartbeat_s=0.4, waiting="round 1: starting the trainer")
    time.sleep(1.3)
    view.update("c0", phase="compiling", steps=0, total_steps=2048)
    time.sleep(0.5)
    view.close()
    lines = out.getvalue().splitlines()
    waits = [line for line in lines if line.startswith("[round 1: starting the trainer] ")]
    assert len(waits) >= 2 and waits[-1].endswith(" 1 s")  # "[round 1: starting the trainer] 1 s": it ticked
    assert lines.index(waits[-1]) < lines.index(next(line for line in lines if line.startswith("[c0] compiling")))
    assert not any("starting the trainer" in line for line in lines[lines.index(waits[-1]) + 1:])
