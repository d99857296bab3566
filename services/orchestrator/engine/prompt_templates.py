"""Versioned prompt templates (the paper's Appendix A), loaded from files and filled strictly.

Each template file starts with `# variables: a, b` naming the placeholders `{a}`, `{b}` it takes.
Only those are substituted — JSON braces and the masked XML's `{p1}` stay as written — and
rendering fails if a declared variable is missing or an undeclared one is passed, so a prompt
never goes out with a hole in it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from importlib import resources

PROMPT_VERSION = "v1"
# Revisions within a version keep the paper's prompts word for word where they apply (prompts/HISTORY.md).
PROMPT_REVISION = "v1.1"
_HEADER = re.compile(r"^# variables:(.*)$")


class PromptError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True)
class Template:
    name: str
    variables: tuple[str, ...]
    body: str

    def render(self, **values: object) -> str:
        missing = [v for v in self.variables if v not in values]
        extra = [k for k in values if k not in self.variables]
        if missing or extra:
            raise PromptError(f"prompt {self.name!r} takes {list(self.variables)}; missing {missing}, unexpected {extra}")
        text = self.body
        for name in self.variables:
            text = text.replace("{" + name + "}", str(values[name]))
        return text


def _root(version: str):
    return resources.files("services.orchestrator.engine.prompts").joinpath(version)


@cache
def template(name: str, version: str = PROMPT_VERSION) -> Template:
    path = _root(version).joinpath(f"{name}.txt")
    if not path.is_file():
        raise PromptError(f"no prompt template {name!r} in version {version}")
    first, _, body = path.read_text().partition("\n")
    header = _HEADER.match(first)
    if header is None:
        raise PromptError(f"prompt template {name!r} must start with '# variables: ...'")
    variables = tuple(v.strip() for v in header.group(1).split(",") if v.strip())
    return Template(name=name, variables=variables, body=body.rstrip("\n"))


def render(name: str, version: str = PROMPT_VERSION, **values: object) -> str:
    return template(name, version).render(**values)


@cache
def task_text(task: str, part: str, version: str = PROMPT_VERSION) -> str:
    """A task-specific prompt part: `environment`, `constraints` or `masked` (the masked XML)."""
    suffix = "xml" if part == "masked" else "txt"
    path = _root(version).joinpath("tasks", task, f"{part}.{suffix}")
    if not path.is_file():
        raise PromptError(f"no {part} prompt text for task {task!r} in version {version}")
    return path.read_text().rstrip("\n")


@cache
def judge_personas(version: str = PROMPT_VERSION) -> dict[str, dict[str, str]]:
    return json.loads(_root(version).joinpath("judges.json").read_text())
