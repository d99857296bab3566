"""The report of a real stored run: the suite's one real `d2c run` (MJX training), reported by `d2c report`."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cli.main import main
from services.orchestrator.reports import figures as f


def check_real_report(out: Path, run_id: str, report_dir: Path, capsys) -> None:
    assert main(["report", "--run", run_id, "--db", str(out / "d2c.sqlite"), "-o", str(report_dir)]) == 0
    printed = capsys.readouterr().out
    archive = json.loads((out / "archive.json").read_text())
    md = (report_dir / "report.md").read_text()
    html = (report_dir / "report.html").read_text()

    # Every figure the markdown links exists, and the HTML carries the same figures inline.
    links = [link for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md) if link.startswith("figures/")]
    assert {"figures/best_so_far.png", "figures/best_design.png", "figures/training_curve.png",
            "figures/round_winners.png", "figures/pareto_front.png", "figures/perturbation_bars.png"} <= set(links)
    assert html.count('src="data:image/png;base64,') == len(links)

    # The best candidate and the other round's winner in motion: mp4 files a player decodes (one frame per
    # counted step of the stored episode, 320x240), embedded in the HTML, linked from the markdown's thumbnails.
    from shared.video import read_video

    best = archive["best"]
    videos = sorted(p.name for p in (report_dir / "videos").iterdir())
    assert "best_episode.mp4" in videos and "best_episode.webp" in videos
    assert len([v for v in videos if v.startswith("round_") and v.endswith("_winner_episode.mp4")]) == 1
    rollout = np.load(out / "best" / "rollout.npz")
    assert read_video(report_dir / "videos" / "best_episode.mp4")[:3] == (int(rollout["counted"].sum()), 320, 240)
    assert html.count('<video src="data:video/mp4;base64,') == 2
    assert "[![The best candidate" in md and "](videos/best_episode.mp4)" in md
    assert "a sum over steps (metres × steps), not a distance" in md and 'id="score-definition"' in html
    best_row = next(c for c in archive["candidates"] if c["candidate_id"] == best)
    std = best_row["metrics"]["score_std"]
    assert f"S = {best_row['s']:,.1f} ± {std:,.1f}" in md
    assert not re.search(r'(src|href)="(https?:)?//', html)
    assert f"html: {report_dir / 'report.html'}" in printed

    # The best design is really rendered: a picture of the declared size with more than one colour.
    with Image.open(report_dir / "figures" / "best_design.png") as image:
        assert image.size == f.size_px("gallery_cell")
        pixels = np.asarray(image.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50

    # Tables hold the stored numbers: the per-round winners' S, the best reward program, the ledger's calls.
    for c in archive["candidates"]:
        assert f"| {c['candidate_id']} | {c['round']} |" in md.replace("\\_", "_")
        assert f"{c['s']:,.1f}" in md
    reward = (out / "best" / "reward.py").read_text().rstrip()
    assert reward in md
    from services.orchestrator.storage import Database, DatabaseLedger

    db = Database(f"sqlite:///{out / 'd2c.sqlite'}")  # the run database holds the ledger (llm_calls)
    try:
        calls = sum(1 for e in DatabaseLedger(db).entries(run_id) if e.outcome.value in ("ok", "invalid"))
    finally:
        db.dispose()
    total = next(line for line in md.splitlines() if line.startswith("| Total |"))
    assert total.split(" | ")[5] == str(calls)
    assert "| **State** | succeeded |" in md and "## Judges' critiques" in md


@pytest.mark.slow
@pytest.mark.timeout(2400)  # includes the shared real run's setup (MJX compiles on a busy 2-core machine)
def test_report_of_the_suites_real_run(real_run, tmp_path, capsys):
    check_real_report(real_run.out, real_run.run_id, tmp_path / "report", capsys)
