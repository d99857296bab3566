"""What `d2c run` leaves in its output folder: best/, archive.json, transcript.md."""

from __future__ import annotations

import json
import shutil
import textwrap
from pathlib import Path

from services.orchestrator.engine.engine import RunOutcome
from shared.tasks import get_task
from shared.wording import shape


def write_outputs(outcome: RunOutcome, out_dir: str | Path) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"archive": out / "archive.json", "transcript": out / "transcript.md"}
    archive = {
        "run_id": outcome.run_id,
        "spec": outcome.spec.model_dump(mode="json"),
        "candidate_budget": outcome.candidate_budget,
        "best": outcome.best.candidate_id if outcome.best else None,
        "best_per_round": outcome.best_per_round,
        "reliability": {**outcome.reliability.model_dump(), **outcome.reliability.rates()},
        "candidates": [c.model_dump(mode="json") for c in outcome.archive],
    }
    _write(paths["archive"], json.dumps(archive, indent=1))
    _write(paths["transcript"], transcript(outcome))
    if outcome.best is not None:
        paths["best"] = write_best(outcome, out / "best")
    return paths


def write_best(outcome: RunOutcome, best_dir: Path) -> Path:
    best = outcome.best
    task = get_task(outcome.spec.task)
    best_dir.mkdir(parents=True, exist_ok=True)
    _write(best_dir / "design.xml", task.design_space.to_xml(best.params, outcome.spec.physics))
    _write(best_dir / "reward.py", best.reward_source if best.reward_source is not None else task.stock_reward_source())
    if best.artifact_dir and Path(best.artifact_dir).is_dir():
        for name in ("result.json", "policy.msgpack", "curve.json", "rollout.npz", "rollout.mp4", "rollout.webp",
                     "video.json"):
            src = Path(best.artifact_dir) / name
            if src.is_file():
                shutil.copyfile(src, best_dir / name)
    if not (best_dir / "result.json").exists():
        _write(best_dir / "result.json", best.model_dump_json(indent=1))
    return best_dir


def archive_table(outcome: RunOutcome, limit: int = 20) -> str:
    """The best candidates as a text table (S ± std, the untrained policy's S, the near-untrained flag), then what
    S is, and a warning when the best is within noise of its untrained policy."""
    from shared.scoring import S_DEFINITION, near_untrained

    rows = sorted(outcome.archive, key=lambda c: (-c.score, c.candidate_id))[:limit]
    lines = [f"{'rank':>4}  {'candidate':<36} {'round':>5} {'S ± std':>17} {'untrained':>9} {'S_3d':>10} "
             f"{'S_p10':>10} {'robust':>6}  state"]

    def cell(value: float | None, width: int, digits: int) -> str:
        return f"{value:{width}.{digits}f}" if value is not None else f"{'-':>{width}}"

    for rank, c in enumerate(rows, start=1):
        std, untrained = c.metrics.get("score_std"), c.metrics.get("score_untrained")
        s = "-" if c.s is None else f"{c.s:.1f}" + ("" if std is None else f" ± {std:.1f}")
        flag = "  ≈ untrained" if near_untrained(c.s, std, untrained) else ""
        # S_p10 and robustness = S_p10 / S: the robustness evaluation (docs/evaluation.md), '-' without it.
        lines.append(f"{rank:>4}  {c.candidate_id[-36:]:<36} {c.round:>5} {s:>17} {cell(untrained, 9, 1)} "
                     f"{cell(c.s_3d, 10, 1)} {cell(c.metrics.get('robust_s_p10'), 10, 1)} "
                     f"{cell(c.metrics.get('robustness'), 6, 2)}  {c.state.value}{flag}")
    best = outcome.best
    if best is not None and near_untrained(best.s, best.metrics.get("score_std"), best.metrics.get("score_untrained")):
        lines.append(f"warning: the best S ({best.s:.1f}) is within one standard deviation of its untrained policy's "
                     f"({best.metrics['score_untrained']:.1f}): training did not help beyond noise")
    lines.append(textwrap.fill(S_DEFINITION, width=110))
    return "\n".join(lines)


def transcript(outcome: RunOutcome) -> str:
    spec = outcome.spec
    task = get_task(spec.task)
    names = task.design_space.names
    lines = [f"# Debate transcript — run {outcome.run_id}", "",
             f"Task **{spec.task}**, method **{spec.method.value}**, "
             f"{shape(spec.rounds, spec.designs, spec.rewards)}, "
             f"budget {spec.budget}, LLM `{spec.llm}`, seed {spec.seed}.", ""]

    def params(p: list[float] | None) -> str:
        return "invalid" if p is None else ", ".join(f"{n}={v:g}" for n, v in zip(names, p, strict=True))

    for r in outcome.rounds:
        lines += [f"## Round {r.round}", ""]
        lines += [f"> {note}" for note in r.notes]
        critiques = {c.index: c.text for c in r.critiques}
        for t in r.theses:
            lines += [f"### Thesis {t.index}", "", f"- parameters: {params(t.params)}",
                      f"- rationale: {t.description or '-'}"]
            if t.attempts > 1:
                lines.append(f"- validation: {t.attempts} attempts; errors: {'; '.join(t.errors) or '-'}")
            if t.index in critiques:
                lines.append(f"- antithesis (control agent): {critiques[t.index]}")
            lines.append("")
        for s in r.syntheses:
            lines += [f"### Synthesis {s.index}", "", f"- parameters: {params(s.params)}",
                      f"- rationale: {s.description or '-'}", ""]
        if r.candidates:
            lines += ["### Candidates", "", "| candidate | design | reward | S ± std | S_3d | state |",
                      "| --- | --- | --- | --- | --- | --- |"]
            for c in sorted(r.candidates, key=lambda c: (-c.score, c.candidate_id)):
                std = c.metrics.get("score_std")
                s = (f"{c.s:.1f}" + ("" if std is None else f" ± {std:.1f}")) if c.s is not None else "-"
                s3 = f"{c.s_3d:.1f}" if c.s_3d is not None else "-"
                lines.append(f"| {c.candidate_id} | {c.design_index} | {c.reward_index} | {s} | {s3} | "
                             f"{c.state.value}{' (' + c.error + ')' if c.error else ''} |")
            lines.append("")
        if r.winner_id:
            lines += [f"**Round winner:** {r.winner_id}", ""]
        for j in r.judges:
            lines.append(f"- **{j.persona} judge:** {j.observation or 'nothing notable'}")
        if r.judges:
            lines.append("")
    if outcome.best:
        lines += ["## Outcome", "", f"Best: {outcome.best.candidate_id} with S = {outcome.best.s:.1f} "
                  f"(S_3d = {outcome.best.s_3d:.1f}); parameters {params(outcome.best.params)}.", ""]
        if outcome.best.reward_source:
            lines += ["```python", outcome.best.reward_source.rstrip(), "```", ""]
    return "\n".join(lines)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)
