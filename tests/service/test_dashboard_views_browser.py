"""The dashboard's analysis views in a real browser (Debian's chromium driven by Playwright).

1. A real `d2c run` output folder (the suite's shared real run: MJX training, offline agents) opened with
   `d2c serve --db OUT/d2c.sqlite`: the run page's S ± std, the best candidate's video playing, the history,
   parallel coordinates and importance views, the filter, the CSV export; the candidate page's video and
   untrained S; the footer's definition of S. The rendered video file itself is decoded and checked.
2. A service with the scripted trainer and two runs: the comparison view, importance bars, the S filter.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import sqlite3
from pathlib import Path

import httpx
import numpy as np
import pytest
from service_helpers import REPO, TOKEN, Server, wait_for
from test_service_browser import CHROMIUM, CHROMIUM_ARGS, _screenshot

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is missing: "
                                 "apt-get update && apt-get install -y chromium")]


def _browser(pw, tmp_path: Path, problems: dict):
    context = pw.chromium.launch_persistent_context(
        str(tmp_path / "chromium-profile"), executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
        viewport={"width": 1320, "height": 900}, accept_downloads=True)
    page = context.new_page()
    page.on("pageerror", lambda e: problems["errors"].append(str(e)))
    page.on("console", lambda m: problems["console"].append(m.text) if m.type in ("error", "warning") else None)
    page.on("response", lambda r: problems["failed"].append(f"{r.status} {r.url}") if r.status >= 400 else None)
    page.set_default_timeout(60_000)
    from playwright.sync_api import expect

    expect.set_options(timeout=90_000)  # a loaded 2-core machine: every redraw waits for the API
    return context, page


def _check(problems: dict) -> None:
    assert not problems["errors"], problems["errors"]
    assert not problems["failed"], problems["failed"]
    assert not [m for m in problems["console"] if "Content Security Policy" in m or "Refused to" in m], \
        problems["console"]


@pytest.mark.timeout(2400)
def test_a_d2c_run_folder_opens_in_the_dashboard_with_videos_history_and_exports(real_run, tmp_path):
    from playwright.sync_api import expect, sync_playwright

    from shared.video import read_video

    store = tmp_path / "run-folder"
    shutil.copytree(real_run.out, store)  # the server writes (migrations, its executor): not the shared one
    with sqlite3.connect(store / "d2c.sqlite") as db:
        rows = db.execute("SELECT id, artifact_dir, s FROM candidates WHERE run_id = ? ORDER BY id",
                          (real_run.run_id,)).fetchall()
    assert len(rows) == 2
    # Each trained candidate's episode was rendered at the end of training: decode the file a player gets.
    for _, artifact_dir, _ in rows:
        folder = store / "artifacts" / artifact_dir
        rollout = np.load(folder / "rollout.npz")
        frames, width, height, seconds = read_video(folder / "rollout.mp4")
        assert (frames, width, height) == (int(rollout["counted"].sum()), 320, 240)
        assert seconds == pytest.approx(frames * float(rollout["dt"]), rel=0.05)
        assert json.loads((folder / "video.json").read_text())["ok"] is True

    # `d2c render-rollout` by run id and candidate id renders the same episode again, elsewhere.
    from cli.main import main

    again = tmp_path / "again"
    assert main(["render-rollout", "--run", real_run.run_id, "--candidate", rows[0][0], "--db",
                 str(store / "d2c.sqlite"), "--out", str(again)]) == 0
    assert read_video(again / "rollout.mp4")[:3] == read_video(store / "artifacts" / rows[0][1] / "rollout.mp4")[:3]
    assert main(["render-rollout", "--run", real_run.run_id, "--candidate", "nope", "--db",
                 str(store / "d2c.sqlite")]) == 1

    env = {**os.environ, "D2C_API_TOKEN": TOKEN, "MUJOCO_GL": "egl", "D2C_POLL_INTERVAL_S": "0.3",
           "PYTHONPATH": str(REPO)}
    env.pop("D2C_TRAINER_FACTORY", None)
    server = Server(tmp_path, env, store=["--db", str(store / "d2c.sqlite")])
    server.start()
    problems = {"errors": [], "console": [], "failed": []}
    try:
        api = server.get(f"/api/runs/{real_run.run_id}")
        assert api["state"] == "succeeded" and api["best"]["video"]["ok"] is True
        archive = server.get(f"/api/runs/{real_run.run_id}/archive")
        with sync_playwright() as pw:
            context, page = _browser(pw, tmp_path, problems)
            page.goto(f"{server.url}/#token={TOKEN}")
            expect(page.locator(f"#runs-table tr[data-run='{real_run.run_id}']")).to_be_visible()
            page.goto(f"{server.url}/#/runs/{real_run.run_id}")
            expect(page.locator("#best-s")).to_have_text(f"{api['best']['s']:.1f}")
            expect(page.locator("#best-s-std")).to_have_text(f" ± {api['best']['s_std']:.1f}")
            # The browser decoded the video's header (its size): element properties, since the page's CSP
            # forbids the eval that wait_for_function's predicates need.
            best_video = page.locator("#best-design video.rollout")
            expect(best_video).to_have_js_property("videoWidth", 320)
            expect(best_video).to_have_js_property("videoHeight", 240)
            expect(page.locator("#history-chart circle.candidate-dot")).to_have_count(2)
            expect(page.locator("#history-chart circle.untrained-dot")).to_have_count(2)
            expect(page.locator("#parallel-chart polyline.pc-line")).to_have_count(2)
            expect(page.locator("#parallel-chart line.pc-axis")).to_have_count(len(archive["parameter_names"]) + 1)
            expect(page.locator("#importance-chart")).to_contain_text(
                "2 scored candidate(s); parameter importance needs at least 3")
            expect(page.locator("#score-definition")).to_contain_text("a sum over steps")
            rows_locator = page.locator("#candidates-table tbody tr")
            expect(rows_locator).to_have_count(2)
            page.fill("#filter-text", "-r2-")
            expect(rows_locator).to_have_count(1)
            expect(page.locator("#filter-count")).to_have_text("showing 1 of 2")
            assert page.evaluate("document.activeElement.id") == "filter-text"  # typing is not interrupted
            page.fill("#filter-text", "")
            expect(rows_locator).to_have_count(2)
            _screenshot(page, tmp_path, "run-analysis")

            with page.expect_download() as download:
                page.click("#export-csv")
            saved = tmp_path / "export.csv"
            download.value.save_as(saved)
            table = list(csv.DictReader(io.StringIO(saved.read_text())))
            assert {r["id"] for r in table} == {r[0] for r in rows}
            assert {r["id"]: float(r["s"]) for r in table} == pytest.approx({r[0]: r[2] for r in rows})

            best_id = api["best"]["candidate_id"]
            page.click(f"#candidates-table tr[data-candidate='{best_id}']")
            page.wait_for_url(f"**/#/candidates/{best_id}")
            expect(page.locator("#video-panel video")).to_have_js_property("videoWidth", 320)
            detail = server.get(f"/api/candidates/{best_id}")
            assert detail["s_untrained"] == pytest.approx(detail["curve"][0]["s"])
            expect(page.locator("#candidate-s-untrained")).to_have_text(f"{detail['s_untrained']:.1f}")
            expect(page.locator("#candidate-s-std")).to_have_text(f" ± {detail['s_std']:.1f}")
            expect(page.locator("#video-status")).to_contain_text(f"{detail['video']['frames']} frames")
            assert page.locator("#curve-chart").get_attribute("data-series") == "s"
            _screenshot(page, tmp_path, "candidate-video")
            context.close()
    finally:
        server.stop()
    _check(problems)


@pytest.mark.timeout(600)
def test_runs_compare_side_by_side_and_the_importance_and_filters_follow_the_archive(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    env = {**os.environ, "D2C_API_TOKEN": TOKEN, "MUJOCO_GL": "egl", "D2C_POLL_INTERVAL_S": "0.2",
           "PYTHONPATH": os.pathsep.join([str(REPO / "tests" / "service"), str(REPO)]),
           "D2C_TRAINER_FACTORY": "scripted_trainer:make_trainer", "D2C_TEST_TRAIN_DELAY_S": "0.1",
           "D2C_REWARD_DRY_RUN": "false"}
    server = Server(tmp_path, env)
    server.start()
    problems = {"errors": [], "console": [], "failed": []}
    try:
        ids = []
        for seed in (0, 1):
            created = httpx.post(server.url + "/api/runs", headers=server.headers, timeout=10,
                                 json={"task": "swimmer", "rounds": 2, "designs": 2, "rewards": 1, "budget": "smoke",
                                       "llm": "offline", "seed": seed})
            assert created.status_code == 201, created.text
            ids.append(created.json()["id"])
        for run_id in ids:
            wait_for(lambda run_id=run_id: server.get(f"/api/runs/{run_id}")["state"] == "succeeded", timeout=300,
                     interval=0.5, what=f"run {run_id} to succeed")
        archive = server.get(f"/api/runs/{ids[0]}/archive")
        importance = httpx.get(f"{server.url}/api/runs/{ids[0]}/importance", headers=server.headers,
                               timeout=180).json()  # the first estimate loads scikit-learn
        assert importance["reason"] is None and len(importance["parameters"]) == len(archive["parameter_names"])
        with sync_playwright() as pw:
            context, page = _browser(pw, tmp_path, problems)
            page.goto(f"{server.url}/#token={TOKEN}")
            for run_id in ids:
                page.check(f".compare-pick[data-run='{run_id}']")
            expect(page.locator("#compare-runs")).to_have_text("Compare selected (2)")
            page.click("#compare-runs")
            page.wait_for_url("**/#/compare/*")
            expect(page.locator("#compare-table tbody tr")).to_have_count(2)
            expect(page.locator("#compare-chart g.run-series")).to_have_count(2)
            for run_id in ids:
                best = server.get(f"/api/runs/{run_id}")["best"]
                expect(page.locator(f"#compare-table tr[data-run='{run_id}'] .best-s")).to_contain_text(
                    f"{best['s']:.1f}")
            _screenshot(page, tmp_path, "compare")

            page.goto(f"{server.url}/#/runs/{ids[0]}")
            bars = page.locator("#importance-chart rect.bar")
            expect(bars).to_have_count(len(importance["parameters"]))
            assert bars.first.get_attribute("data-param") == importance["parameters"][0]["name"]
            scores = sorted(c["s"] for c in archive["candidates"])
            threshold = (scores[1] + scores[2]) / 2  # two above it
            page.fill("#filter-min-s", f"{threshold:.3f}")
            expect(page.locator("#candidates-table tbody tr")).to_have_count(2)
            page.fill("#filter-min-s", "")
            page.select_option("#filter-round", "2")
            expect(page.locator("#candidates-table tbody tr")).to_have_count(
                sum(1 for c in archive["candidates"] if c["round"] == 2))
            # The scripted trainer leaves no rollout: the video's absence is explained, the candidate is fine.
            first = archive["candidates"][0]["id"]
            page.goto(f"{server.url}/#/candidates/{first}")
            expect(page.locator("#video-status")).to_contain_text("no video: ")
            expect(page.locator("#candidate-id .badge")).to_have_text("succeeded")
            context.close()
    finally:
        server.stop()
    _check(problems)
