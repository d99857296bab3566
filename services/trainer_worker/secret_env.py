"""Keep LLM provider keys (and any other credentials) out of trainer processes.

Trainers run LLM-written reward code, so they must hold no keys. Three layers, because each alone
has a hole (docs/training.md, "Trainer pool"):

1. `hidden_from_children()`: while a local Ray runtime starts, secret variables are removed from
   `os.environ`, so the raylet, and every worker it forks, never inherits them: they are in neither
   `os.environ` nor the process's initial environment block (/proc/<pid>/environ). Without this a
   local runtime hands the starting process's whole environment to every worker (DESIGN.md §6).
2. `runtime_env_overrides()`: the actor's runtime_env sets every *known* key variable to "" so a
   node started elsewhere with keys exported still overrides them. Not enough alone: it only covers
   names listed in advance, an empty variable still exists, and the original value stays in the
   worker's initial environment block.
3. `scrub_environ()`: the actor's `__init__` deletes every variable whose *name* looks secret
   (patterns, not a list) before any job runs, so a key exported under an unforeseen name
   (MY_PROVIDER_API_KEY, D2C_LLM_KEY, ...) is gone from `os.environ` too.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
from collections.abc import Iterator, MutableMapping

# Variable names (upper-cased) that are credentials. fnmatch patterns.
SECRET_PATTERNS = (
    "*API_KEY*", "*APIKEY*", "*_KEY", "D2C_*KEY*", "*TOKEN*", "*SECRET*", "*PASSWORD*", "*PASSWD*",
    "*CREDENTIAL*", "*PRIVATE_KEY*", "*ACCESS_KEY*", "*SESSION_KEY*", "*AUTH*",
)
# Ray's own settings (an auth token of the cluster the trainer joins) and build flags are not provider
# keys; a trainer needs them.
KEEP_PREFIXES = ("RAY_", "XLA_", "JAX_", "CUDA_", "NVIDIA_", "MUJOCO_", "PYTHON", "OMP_")
# Known provider variables, overridden with "" in the runtime_env (layer 2).
KNOWN_KEY_VARIABLES = (
    "OPENAI_API_KEY", "ANTHROPIC_API_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY", "AZURE_API_KEY",
    "AZURE_OPENAI_API_KEY", "DEEPSEEK_API_KEY", "MISTRAL_API_KEY", "COHERE_API_KEY", "GROQ_API_KEY",
    "OPENROUTER_API_KEY", "TOGETHER_API_KEY", "TOGETHERAI_API_KEY", "XAI_API_KEY", "FIREWORKS_API_KEY",
    "HUGGINGFACE_API_KEY", "HF_TOKEN", "REPLICATE_API_TOKEN", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY",
    "AWS_SESSION_TOKEN", "LITELLM_API_KEY", "LITELLM_MASTER_KEY", "D2C_OPENAI_API_KEY", "D2C_ANTHROPIC_API_KEY",
    "D2C_LLM_API_KEY", "D2C_GATEWAY_API_KEY",
)


def is_secret_name(name: str) -> bool:
    upper = name.upper()
    if upper.startswith(KEEP_PREFIXES):
        return False
    return any(fnmatch.fnmatchcase(upper, pattern) for pattern in SECRET_PATTERNS)


def secret_names(environ: MutableMapping[str, str] | None = None) -> list[str]:
    environ = os.environ if environ is None else environ
    return sorted(name for name in environ if is_secret_name(name))


def scrub_environ(environ: MutableMapping[str, str] | None = None) -> list[str]:
    """Delete every secret-looking variable; returns the names removed (never the values)."""
    environ = os.environ if environ is None else environ
    removed = secret_names(environ)
    for name in removed:
        del environ[name]
    return removed


def runtime_env_overrides() -> dict[str, str]:
    return dict.fromkeys(KNOWN_KEY_VARIABLES, "")


@contextlib.contextmanager
def hidden_from_children() -> Iterator[list[str]]:
    """Remove secret variables from os.environ for the duration (processes started inside inherit none);
    they are restored afterwards, so the calling process (e.g. the gateway's) keeps its keys."""
    saved = {name: os.environ[name] for name in secret_names()}
    for name in saved:
        del os.environ[name]
    try:
        yield sorted(saved)
    finally:
        os.environ.update(saved)
