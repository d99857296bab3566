"""Step stores: in memory (tests) and a SQLite file (`d2c run`)."""

from __future__ import annotations

import json
import sqlite3
import threading
from collections.abc import Iterable
from pathlib import Path


class InMemoryStepStore:
    def __init__(self) -> None:
        self._data: dict[tuple[str, str], str] = {}
        self._lock = threading.Lock()
        self.writes = 0

    def get(self, run_id: str, key: str) -> dict | None:
        with self._lock:
            raw = self._data.get((run_id, key))
        return None if raw is None else json.loads(raw)

    def put(self, run_id: str, key: str, payload: dict) -> None:
        text = json.dumps(payload, allow_nan=False)
        with self._lock:
            self._data[(run_id, key)] = text
            self.writes += 1

    def keys(self, run_id: str) -> Iterable[str]:
        with self._lock:
            return [k for (r, k) in self._data if r == run_id]


class SQLiteStepStore:
    """One table `engine_steps(run_id, key, payload)`; WAL so readers never block the run."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(self.path, timeout=30.0, check_same_thread=False, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        self._conn.execute("PRAGMA busy_timeout=30000")
        self._conn.execute("CREATE TABLE IF NOT EXISTS engine_steps (run_id TEXT NOT NULL, key TEXT NOT NULL, "
                           "payload TEXT NOT NULL, PRIMARY KEY (run_id, key))")

    def get(self, run_id: str, key: str) -> dict | None:
        with self._lock:
            row = self._conn.execute("SELECT payload FROM engine_steps WHERE run_id = ? AND key = ?",
                                     (run_id, key)).fetchone()
        return None if row is None else json.loads(row[0])

    def put(self, run_id: str, key: str, payload: dict) -> None:
        text = json.dumps(payload, allow_nan=False)
        with self._lock:
            self._conn.execute("INSERT OR REPLACE INTO engine_steps (run_id, key, payload) VALUES (?, ?, ?)",
                               (run_id, key, text))

    def keys(self, run_id: str) -> Iterable[str]:
        with self._lock:
            return [r[0] for r in self._conn.execute("SELECT key FROM engine_steps WHERE run_id = ? ORDER BY key",
                                                     (run_id,))]

    def runs(self) -> list[str]:
        with self._lock:
            return [r[0] for r in self._conn.execute("SELECT DISTINCT run_id FROM engine_steps ORDER BY run_id")]

    def close(self) -> None:
        with self._lock:
            self._conn.close()
