"""Design pictures: PNGs rendered by the server from (task, parameters), cached on disk by content hash."""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Sequence
from pathlib import Path


class PictureError(RuntimeError):
    """Rendering is not possible here (no OpenGL backend)."""


class PictureCache:
    def __init__(self, folder: Path, width: int = 320, height: int = 240):
        self.folder = Path(folder)
        self.width, self.height = width, height
        self._lock = threading.Lock()  # one OpenGL context at a time

    def key(self, task: str, params: Sequence[float]) -> str:
        payload = json.dumps([task, [float(p) for p in params], self.width, self.height])
        return hashlib.sha256(payload.encode()).hexdigest()

    def path(self, task: str, params: Sequence[float]) -> Path:
        """The PNG of the design, rendered now if it is not cached yet."""
        target = self.folder / f"{self.key(task, params)}.png"
        if target.is_file():
            return target
        with self._lock:
            if target.is_file():
                return target
            from shared.render import RenderError, render_design, save_png
            from shared.tasks import get_task

            try:
                image = render_design(get_task(task), list(params), width=self.width, height=self.height)
            except RenderError as exc:
                raise PictureError(str(exc)) from None
            tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
            save_png(image, tmp)
            tmp.replace(target)
        return target
