"""Live training progress on stderr, for `d2c train` and `d2c run`.

On a terminal: rich progress bars, one per candidate, redrawn four times a second, so the elapsed time
ticks while JAX compiles (a program's first compile takes minutes) and steps, steps/s and ETA show while
it trains. Piped (not a TTY): plain lines, one per phase change and, while a phase lasts, one every
`heartbeat_s` with the time it has taken so far; never a carriage return.

The events are the trainer's (services/trainer_worker/progress.py): phase, steps, total steps, elapsed,
steps/s and cache_hit. A batched program reports steps only when it returns; while it runs, the ETA is
the previous run of a program of the same size in this process, marked "≈".
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field

_LABELS = {"compiling": "compiling", "training": "training", "evaluating": "evaluating", "writing": "writing",
           "done": "done"}


@dataclass
class _Candidate:
    label: str
    phase: str = "compiling"
    steps: int = 0
    total: int = 0
    rate: float | None = None
    cache_hit: bool | None = None
    started: float = field(default_factory=time.monotonic)
    phase_started: float = field(default_factory=time.monotonic)
    last_line: float = 0.0
    task_id: object = None


def _duration(seconds: float) -> str:
    seconds = max(int(seconds), 0)
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


class TrainingView:
    """Call with trainer progress (`update(candidate_id, phase=..., steps=..., ...)`); `close()` at the end."""

    def __init__(self, stream=None, *, tty: bool | None = None, heartbeat_s: float = 15.0, prefix: str = "",
                 waiting: str | None = None):
        """`waiting`: what is shown, with a ticking clock, until the first candidate's event arrives (a trainer
        process that is still starting, or preparing the batch)."""
        self.stream = stream or sys.stderr
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self.heartbeat_s = heartbeat_s
        self.prefix = prefix
        self._lock = threading.Lock()
        self._candidates: dict[str, _Candidate] = {}
        self._train_seconds: dict[int, float] = {}  # total steps -> seconds the last such training took
        self._progress = None
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        self._waiting = _Candidate(label=waiting, phase="waiting") if waiting else None
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn

            self._progress = Progress(TextColumn("{task.description}"), BarColumn(bar_width=24),
                                      TextColumn("{task.fields[status]}"),
                                      console=Console(file=self.stream), refresh_per_second=4, transient=False)
            self._progress.start()
            if self._waiting is not None:
                self._draw(self._waiting, time.monotonic())
            self._ticker = threading.Thread(target=self._tick, name="d2c-progress", daemon=True)
            self._ticker.start()
        else:
            if self._waiting is not None:
                self._line(self._waiting, time.monotonic())
        if not self.tty and heartbeat_s > 0:
            self._ticker = threading.Thread(target=self._heartbeat, name="d2c-progress", daemon=True)
            self._ticker.start()

    # ---- events -------------------------------------------------------------------------------------
    def update(self, candidate_id: str, *, phase: str, steps: int, total_steps: int,
               steps_per_second: float | None = None, cache_hit: bool | None = None, label: str | None = None,
               **_ignored) -> None:
        now = time.monotonic()
        with self._lock:
            if self._waiting is not None:  # the trainer has begun: the waiting row gives way to the candidates
                if self._progress is not None and self._waiting.task_id is not None:
                    self._progress.remove_task(self._waiting.task_id)
                self._waiting = None
            c = self._candidates.get(candidate_id)
            if c is None:
                c = self._candidates[candidate_id] = _Candidate(label=label or candidate_id)
            changed = phase != c.phase or c.last_line == 0.0
            if phase != c.phase:
                if c.phase == "training":
                    self._train_seconds[c.total or total_steps] = now - c.phase_started
                c.phase, c.phase_started = phase, now
            c.steps, c.total = steps, total_steps
            c.rate = steps_per_second if steps_per_second else c.rate
            c.cache_hit = cache_hit if cache_hit is not None else c.cache_hit
            if self.tty:
                self._draw(c, now)
            elif changed or (steps and now - c.last_line >= min(self.heartbeat_s, 5.0)):
                self._line(c, now)

    def say(self, text: str) -> None:
        """A line of the caller's own, above the bars on a terminal."""
        if self._progress is not None:
            self._progress.console.print(text, markup=False, highlight=False, soft_wrap=True)
        else:
            with self._lock:
                self.stream.write(text + "\n")
                self.stream.flush()

    def event(self, event, label: str | None = None) -> None:
        """A ProgressEvent (services/trainer_worker/progress.py) as it arrives from train_candidate."""
        self.update(event.candidate_id, phase=event.phase, steps=event.steps, total_steps=event.total_steps,
                    steps_per_second=event.steps_per_second, cache_hit=event.cache_hit, label=label)

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=2)
        if self._progress is not None:
            with self._lock:
                now = time.monotonic()
                for c in self._candidates.values():
                    self._draw(c, now)
            self._progress.stop()

    def __enter__(self) -> TrainingView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- what is shown ---------------------------------------------------------------------------------
    def status(self, c: _Candidate, now: float) -> str:
        """`compiling 1 min 05 s (cache hit)` / `training 12,288/20,480 steps 2,310 steps/s ETA 4 s`."""
        in_phase = now - c.phase_started
        parts = [f"{_LABELS.get(c.phase, c.phase):<10}"]
        if c.phase == "waiting":
            return f"{_duration(in_phase)}"
        if c.phase == "compiling":
            parts.append(_duration(in_phase))
        elif c.phase == "training":
            parts.append(f"{c.steps:,}/{c.total:,} steps")
            if c.rate:
                parts.append(f"{c.rate:,.0f} steps/s")
            eta = self._eta(c, in_phase)
            if eta is not None:
                parts.append(f"ETA {eta}")
            parts.append(f"({_duration(in_phase)})")
        else:
            parts.append(f"{c.steps:,}/{c.total:,} steps" + (f" {c.rate:,.0f} steps/s" if c.rate else ""))
        if c.cache_hit is not None and c.phase != "compiling":
            parts.append("cache hit" if c.cache_hit else "compiled")
        parts.append(f"[{_duration(now - c.started)}]")
        return " ".join(parts)

    def _eta(self, c: _Candidate, in_phase: float) -> str | None:
        if c.rate and c.steps > 0:
            return _duration(max(c.total - c.steps, 0) / c.rate)
        previous = self._train_seconds.get(c.total)
        if previous is not None:  # a program of the same budget ran before in this process
            return "≈ " + _duration(max(previous - in_phase, 0.0))
        return None

    def _line(self, c: _Candidate, now: float) -> None:
        c.last_line = now
        self.stream.write(f"{self.prefix}[{c.label}] {self.status(c, now)}\n")
        self.stream.flush()

    def _draw(self, c: _Candidate, now: float) -> None:
        assert self._progress is not None
        completed = c.steps if c.phase != "done" else max(c.total, c.steps)
        if c.task_id is None:
            c.task_id = self._progress.add_task(c.label, total=max(c.total, 1), completed=completed,
                                                status=self.status(c, now))
        else:
            self._progress.update(c.task_id, total=max(c.total, 1), completed=completed, status=self.status(c, now))

    def _tick(self) -> None:  # a terminal: redraw the statuses so elapsed times tick between events
        while not self._stop.wait(0.5):
            with self._lock:
                now = time.monotonic()
                for c in [*self._candidates.values(), *([self._waiting] if self._waiting else [])]:
                    if c.phase != "done":
                        self._draw(c, now)

    def _heartbeat(self) -> None:  # piped: a line for a phase that lasts (a compile), so the log shows life
        while not self._stop.wait(min(1.0, self.heartbeat_s)):
            with self._lock:
                now = time.monotonic()
                if self._waiting is not None and now - self._waiting.last_line >= self.heartbeat_s:
                    self._line(self._waiting, now)
                waiting = [c for c in self._candidates.values()
                           if c.phase not in ("done",) and now - c.last_line >= self.heartbeat_s]
                # A batch's candidates move together: one line for the first of each phase is enough.
                seen: set[str] = set()
                for c in waiting:
                    if c.phase not in seen:
                        seen.add(c.phase)
                        self._line(c, now)
                    else:
                        c.last_line = now
