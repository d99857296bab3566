"""Which variables count as secrets, and the two local layers that keep them from child processes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from services.trainer_worker import secret_env


@pytest.mark.parametrize("name", ["OPENAI_API_KEY", "ANTHROPIC_API_KEY", "MY_PROVIDER_API_KEY", "D2C_LLM_KEY",
                                  "D2C_GATEWAY_KEYRING", "GITHUB_TOKEN", "some_service_token", "DB_PASSWORD",
                                  "AWS_SECRET_ACCESS_KEY", "AWS_ACCESS_KEY_ID", "GOOGLE_APPLICATION_CREDENTIALS",
                                  "SIGNING_KEY", "PROXY_AUTH"])
def test_secret_names_are_recognised_by_pattern(name):
    assert secret_env.is_secret_name(name)


@pytest.mark.parametrize("name", ["PATH", "HOME", "XLA_PYTHON_CLIENT_PREALLOCATE", "JAX_PLATFORMS", "RAY_ADDRESS",
                                  "RAY_AUTH_TOKEN", "CUDA_VISIBLE_DEVICES", "D2C_JAX_CACHE_DIR", "KEYBOARD_LAYOUT",
                                  "PYTHONPATH", "MUJOCO_GL"])
def test_ordinary_and_runtime_variables_are_kept(name):
    assert not secret_env.is_secret_name(name)


def test_every_known_key_variable_matches_the_patterns():
    assert all(secret_env.is_secret_name(n) for n in secret_env.KNOWN_KEY_VARIABLES)
    assert set(secret_env.runtime_env_overrides().values()) == {""}


def test_scrub_environ_deletes_secrets_and_reports_names_only():
    env = {"OPENAI_API_KEY": "sk-1", "UNFORESEEN_TOKEN": "t", "PATH": "/bin"}
    assert secret_env.scrub_environ(env) == ["OPENAI_API_KEY", "UNFORESEEN_TOKEN"]
    assert env == {"PATH": "/bin"}


def test_children_started_while_hidden_inherit_no_secret(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-parent")
    monkeypatch.setenv("D2C_SOMETHING_KEY", "d2c-parent")
    probe = "import os; print(os.environ.get('OPENAI_API_KEY'), os.environ.get('D2C_SOMETHING_KEY'))"
    with secret_env.hidden_from_children() as hidden:
        assert {"OPENAI_API_KEY", "D2C_SOMETHING_KEY"} <= set(hidden)
        child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert child.stdout.split() == ["None", "None"]
    # The parent keeps its keys afterwards (the gateway still needs them).
    assert os.environ["OPENAI_API_KEY"] == "sk-parent" and os.environ["D2C_SOMETHING_KEY"] == "d2c-parent"
