"""Import hygiene: litellm is imported lazily, and the gateway imports no other service."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import services.llm_gateway as gateway_package

ROOT = Path(gateway_package.__file__).resolve().parents[2]


def test_importing_the_gateway_does_not_import_litellm():
    probe = ("import sys, services.llm_gateway, services.llm_gateway.gateway; "
             "print('litellm' in sys.modules, 'openai' in sys.modules)")
    child = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    assert child.stdout.split() == ["False", "False"]


def test_gateway_imports_no_other_service():
    for path in Path(gateway_package.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            modules = ([a.name for a in node.names] if isinstance(node, ast.Import)
                       else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for module in modules:
                assert not module.startswith(("services.orchestrator", "services.trainer_worker")), (
                    f"{path.relative_to(ROOT)} imports {module}")
                if module == "litellm" or module.startswith("litellm."):
                    assert path.name == "transport.py", f"{path.name} imports litellm"
