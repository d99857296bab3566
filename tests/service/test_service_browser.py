"""The dashboard in a real browser, against `d2c serve` training for real.

Debian's chromium (headless, driven by Playwright) opens the dashboard with the service's token,
submits a tiny run through the form (swimmer, 1 round x 1 design x 1 reward, smoke budget, offline
LLM, the in-process trainer), watches the candidate appear and train, opens it, and checks what each
page shows. Screenshots are left in the test's folder (and in D2C_TEST_SCREENSHOTS, if set).
This is the suite's one end-to-end run with real JAX training (~2-4 minutes on 2 CPU cores).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from service_helpers import REPO, TOKEN, Server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is missing: "
                                 "apt-get update && apt-get install -y chromium")]


def _screenshot(page, tmp_path: Path, name: str) -> Path:
    path = tmp_path / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    target = os.environ.get("D2C_TEST_SCREENSHOTS")
    if target:
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(target) / path.name)
    return path


def test_dashboard_submits_a_run_watches_it_train_and_opens_the_candidate(tmp_path):
    from playwright.sync_api import expect, sync_playwright

    env = {**os.environ, "D2C_API_TOKEN": TOKEN, "MUJOCO_GL": "egl", "D2C_POLL_INTERVAL_S": "0.3",
           "PYTHONPATH": str(REPO)}
    env.pop("D2C_TRAINER_FACTORY", None)
    server = Server(tmp_path, env)
    server.start()
    failed: list[str] = []
    errors: list[str] = []
    console: list[str] = []  # CSP violations are reported on the console ("Refused to ...")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=str(CHROMIUM), headless=True,
                args=CHROMIUM_ARGS, viewport={"width": 1320, "height": 900})
            page = context.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("console", lambda m: console.append(m.text) if m.type in ("error", "warning") else None)
            page.on("response", lambda r: failed.append(f"{r.status} {r.url}") if r.status >= 400 else None)
            page.set_default_timeout(60_000)

            shell = page.goto(f"{server.url}/#token={TOKEN}")
            csp = shell.headers["content-security-policy"]
            assert "script-src 'self'" in csp and "style-src 'self'" in csp and "unsafe-inline" not in csp
            assert shell.headers["x-frame-options"] == "DENY" and shell.headers["x-content-type-options"] == "nosniff"
            expect(page.locator("#new-run")).to_be_visible()
            assert TOKEN not in page.url  # taken out of the address bar
            page.select_option("#run-task", "swimmer")
            page.fill("#run-rounds", "1")
            page.fill("#run-designs", "1")
            page.fill("#run-rewards", "1")
            page.select_option("#run-budget", "smoke")
            page.fill("#run-seed", "0")
            page.click("#submit-run")
            page.wait_for_url("**/#/runs/run-*")
            run_id = page.url.rsplit("/", 1)[-1]
            # Counted nouns in the header; an offline run's estimate says how many requests it makes.
            expect(page.locator("h1 + .muted")).to_contain_text("1 round × 1 design × 1 reward")
            expect(page.locator("#llm-estimate")).to_contain_text("requests")

            # The candidate appears (pending, then training) once the debate is done, then trains for real.
            row = page.locator(f"#candidates-table tr[data-candidate='{run_id}-r1-d0-w0']")
            expect(row).to_be_visible(timeout=180_000)
            expect(row).to_have_attribute("data-state", "succeeded", timeout=480_000)
            expect(page.locator("h1 .badge")).to_have_text("succeeded", timeout=30_000)
            # Inline styles the dashboard sets (progress bars, the run's action bar) apply under the CSP.
            bar = page.locator(".progress > div").first.evaluate("e => e.style.width")
            assert bar.endswith("%"), bar
            best = page.locator("#best-s").inner_text()
            assert float(best) > 0
            expect(page.locator("#best-chart circle")).to_have_count(1)
            expect(page.locator("#transcript .card[data-phase='thesis']")).to_have_count(1)
            expect(page.locator("#transcript .critique")).to_have_count(2)  # antithesis and synthesis critique
            expect(page.locator("#transcript .judge")).to_have_count(4)
            page.wait_for_function("document.querySelectorAll('img.thumb').length > 0 && "
                                   "[...document.querySelectorAll('img.thumb')].every(i => i.naturalWidth > 0)")
            assert float(row.locator("td").nth(4).inner_text()) == float(best)
            page.click("#candidates-table th[data-key='round']")  # sortable: a click sorts by that column
            header = page.locator("#candidates-table th[data-key='round']")
            expect(header).to_have_class(re.compile(r"\bsorted$"))  # descending first
            page.click("#candidates-table th[data-key='round']")
            expect(header).to_have_class(re.compile(r"\bsorted asc$"))
            _screenshot(page, tmp_path, "run")

            row.click()
            page.wait_for_url(f"**/#/candidates/{run_id}-r1-d0-w0")
            expect(page.locator("#candidate-id")).to_contain_text(f"{run_id}-r1-d0-w0")
            assert float(page.locator("#candidate-s").inner_text()) == float(best)
            expect(page.locator("#reward-code")).to_contain_text("def compute_reward")
            expect(page.locator("#reward-check")).to_contain_text("passed at stage dry_run")
            expect(page.locator("#artifacts")).to_contain_text("result.json")
            expect(page.locator("#artifacts")).to_contain_text("policy.msgpack")
            assert page.locator("#curve-chart polyline").count() == 1
            page.wait_for_function("[...document.querySelectorAll('img.picture')].every(i => i.naturalWidth > 0)")
            with page.expect_download() as download:
                page.locator("#artifacts a", has_text="result.json").click()
            saved = tmp_path / "downloaded-result.json"
            download.value.save_as(saved)
            assert f'"candidate_id": "{run_id}-r1-d0-w0"' in saved.read_text()
            _screenshot(page, tmp_path, "candidate")

            page.goto(f"{server.url}/#/")
            expect(page.locator(f"#runs-table tr[data-run='{run_id}'] .badge")).to_have_text("succeeded")
            _screenshot(page, tmp_path, "runs")
            context.close()
    finally:
        server.stop()
    assert not errors, errors
    assert not failed, failed
    assert not [m for m in console if "Content Security Policy" in m or "Refused to" in m], console
    assert TOKEN not in "".join(p.read_text() for p in tmp_path.glob("server-*.log"))
