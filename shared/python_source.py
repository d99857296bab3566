"""Parse Python source safely from many threads.

CPython 3.11's AST constructor keeps a recursion counter that concurrent `ast.parse` calls can
corrupt, raising "SystemError: AST constructor recursion depth mismatch" (python/cpython#106905).
The gateway parses LLM answers in a thread pool, so every parse goes through one lock.
"""

from __future__ import annotations

import ast
import threading

_PARSE_LOCK = threading.Lock()


def parse_source(source: str, filename: str = "<unknown>", mode: str = "exec") -> ast.AST:
    with _PARSE_LOCK:
        return ast.parse(source, filename=filename, mode=mode)
