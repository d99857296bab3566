"""The run analyses the dashboard shows, over a real service: S ± std and the near-untrained flag, parameter
importance, CSV/JSON export, and the rollout video rendered after training (post-step, never failing a candidate)."""

from __future__ import annotations

import csv
import io
import re

import numpy as np
import pytest
from service_fakes import FormulaTrainer, formula_score, write_artifacts
from service_helpers import run_spec, wait_state

from services.orchestrator.engine.ports import TrainingOutcome
from shared.tasks import get_task


@pytest.fixture(scope="session")
def sklearn_loaded():
    """scikit-learn's first import (scipy and its extensions) is a shared set-up, not the test's: 6 s of CPU, far
    more on a loaded machine (tests/tier_limits.py limits session fixtures separately)."""
    import sklearn.ensemble  # noqa: F401


class NoisyTrainer(FormulaTrainer):
    """FormulaTrainer whose candidates carry S's spread and the untrained policy's S, as the real trainers record;
    design 0 of every round is made 'within noise' (S_untrained = S - std/2), the others clearly trained."""

    def __init__(self, rollouts: bool = False):
        super().__init__()
        self.rollouts = rollouts

    def train(self, jobs):
        for job in jobs:
            s = formula_score(job.params, job.reward_source)
            write_artifacts(job.artifact_dir, job.candidate_id, s)
            if self.rollouts:
                _write_rollout(job.artifact_dir, job.task, job.params)
            design = int(re.search(r"-d(\d+)-w\d+$", job.candidate_id).group(1))
            std = 40.0 + design
            untrained = s - std / 2 if design == 0 else s - 10 * std
            yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s, s_3d=1.1 * s,
                                  metrics={"score_std": std, "score_untrained": untrained, "episode_length": 64.0},
                                  artifact_dir=job.artifact_dir)


def _write_rollout(folder: str, task_name: str, params) -> None:
    """design.xml and a short rollout.npz of the design, simulated for real (what the trainers leave)."""
    import mujoco

    task = get_task(task_name)
    xml = task.design_space.to_xml(params)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    qpos = [data.qpos.copy()]
    for i in range(6):
        data.ctrl[:] = np.sin(i + np.arange(model.nu))
        mujoco.mj_step(model, data)
        qpos.append(data.qpos.copy())
    (__import__("pathlib").Path(folder) / "design.xml").write_text(xml)
    np.savez_compressed(f"{folder}/rollout.npz", qpos=np.asarray(qpos, np.float32), counted=np.ones(7, bool),
                        dt=np.float64(model.opt.timestep), task=np.str_(task_name), episode_length=np.int64(6))


def test_candidates_carry_s_std_the_untrained_s_and_the_flag_and_export_as_csv_and_json(make_service, client_for):
    service, app = make_service(trainer=NoisyTrainer(), render_videos=False)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=1, designs=2)).json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    archive = client.get(f"/api/runs/{run_id}/archive").json()
    space = get_task("swimmer").design_space
    assert archive["parameter_bounds"] == [[p.low, p.high] for p in space.parameters]
    by_id = {c["id"]: c for c in archive["candidates"]}
    assert len(by_id) == 2
    for c in by_id.values():
        assert c["s_std"] == 40.0 + c["design_index"]
        assert c["near_untrained"] is (c["design_index"] == 0)
        assert c["s_untrained"] == pytest.approx(c["s"] - (c["s_std"] / 2 if c["design_index"] == 0 else
                                                           10 * c["s_std"]))
    best = run["best"]
    assert best["s_std"] == by_id[best["candidate_id"]]["s_std"]
    assert best["near_untrained"] is by_id[best["candidate_id"]]["near_untrained"]
    assert best["video"] is None  # videos switched off: none attempted

    exported = client.get(f"/api/runs/{run_id}/export.csv")
    assert exported.status_code == 200 and exported.headers["content-type"].startswith("text/csv")
    assert f'filename="{run_id}-candidates.csv"' in exported.headers["content-disposition"]
    table = list(csv.reader(io.StringIO(exported.text)))
    header, rows = table[0], table[1:]
    assert header[:10] == ["id", "round", "design_index", "reward_index", "state", "s", "s_std", "s_untrained",
                           "near_untrained", "s_3d"]
    assert header[14:14 + len(space.names)] == space.names
    assert {"score_std", "score_untrained", "episode_length"} <= set(header[14 + len(space.names):])
    assert len(rows) == 2
    for row in rows:
        record = dict(zip(header, row, strict=True))
        c = by_id[record["id"]]
        assert float(record["s"]) == pytest.approx(c["s"]) and float(record["s_std"]) == c["s_std"]
        assert record["near_untrained"] == str(c["near_untrained"])
        assert [float(record[n]) for n in space.names] == pytest.approx(c["params"])

    document = client.get(f"/api/runs/{run_id}/export.json").json()
    assert document["columns"] == header and document["run"]["id"] == run_id
    assert {c["id"]: c["s"] for c in document["candidates"]} == {i: c["s"] for i, c in by_id.items()}
    assert client.get("/api/runs/run-nope/export.csv").status_code == 404


def test_parameter_importance_is_a_random_forest_over_the_scored_candidates(sklearn_loaded, make_service,
                                                                           client_for):
    service, app = make_service(trainer=NoisyTrainer(), render_videos=False)
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=2, designs=2)).json()["id"]
    assert wait_state(client, run_id)["state"] == "succeeded"
    got = client.get(f"/api/runs/{run_id}/importance")
    body = got.json()
    assert body["candidates"] == 4 and body["reason"] is None and "RandomForestRegressor" in body["method"]
    names = [p["name"] for p in body["parameters"]]
    values = [p["importance"] for p in body["parameters"]]
    assert sorted(names) == sorted(get_task("swimmer").design_space.names)
    assert sum(values) == pytest.approx(1.0) and values == sorted(values, reverse=True)
    # The same estimate as scikit-learn's forest fitted directly on the archive (seeded: deterministic).
    from sklearn.ensemble import RandomForestRegressor

    archive = client.get(f"/api/runs/{run_id}/archive").json()
    forest = RandomForestRegressor(n_estimators=64, random_state=0).fit(
        [c["params"] for c in archive["candidates"]], [c["s"] for c in archive["candidates"]])
    expected = dict(zip(archive["parameter_names"], forest.feature_importances_ / forest.feature_importances_.sum(),
                        strict=True))
    assert {p["name"]: p["importance"] for p in body["parameters"]} == pytest.approx(expected)
    again = client.get(f"/api/runs/{run_id}/importance", headers={"If-None-Match": got.headers["etag"]})
    assert again.status_code == 304



def test_parameter_importance_says_why_there_is_no_estimate(sklearn_loaded):
    from services.orchestrator.analysis.parameter_importance import parameter_importance

    names = ["a", "b"]
    assert parameter_importance(names, [[1, 2], [2, 3]], [1.0, 2.0]) == (
        [], "2 scored candidate(s); parameter importance needs at least 3")
    assert parameter_importance(names, [[1, 2], [2, 3], [3, 1]], [5.0, 5.0, 5.0]) == (
        [], "every scored candidate has the same S: nothing to explain")
    assert parameter_importance(names, [[1, 2]] * 3, [1.0, 2.0, 3.0]) == (
        [], "every scored candidate has the same design: no parameter varies")
    # Only b drives S: it takes (almost) all the importance; a non-finite S is left out.
    rng = np.random.default_rng(0)
    x = rng.uniform(size=(40, 2))
    ranked, reason = parameter_importance(names, x.tolist() + [[0.5, 0.5]], list(7 * x[:, 1]) + [float("nan")])
    assert reason is None and ranked[0][0] == "b" and ranked[0][1] > 0.9


def test_each_trained_candidate_gets_a_video_after_training(make_service, client_for):
    service, app = make_service(trainer=NoisyTrainer(rollouts=True))
    client = client_for(app)
    run_id = client.post("/api/runs", json=run_spec(rounds=1, designs=1)).json()["id"]
    run = wait_state(client, run_id)
    assert run["state"] == "succeeded", run["error"]
    archive = client.get(f"/api/runs/{run_id}/archive").json()
    for c in archive["candidates"]:
        video = client.get(f"/api/candidates/{c['id']}").json()["video"]
        assert video["ok"] is True, video["error"]
        assert video["frames"] == 7 and (video["width"], video["height"]) == (320, 240)
        clip = client.get(video["video_url"])
        assert clip.status_code == 200 and clip.headers["content-type"] == "video/mp4" and clip.content[4:8] == b"ftyp"
        thumb = client.get(video["thumbnail_url"])
        assert thumb.headers["content-type"] == "image/webp" and thumb.content[8:12] == b"WEBP"
    assert run["best"]["video"]["ok"] is True
    files = {a["name"]: a for a in client.get(f"/api/candidates/{c['id']}").json()["artifacts"]}
    assert files["rollout.mp4"]["kind"] == "video" and files["rollout.mp4"]["size_bytes"] == len(clip.content)
    assert files["rollout.webp"]["kind"] == "thumbnail"


def test_a_candidate_without_a_rollout_gets_no_video_and_still_succeeds(make_service, client_for):
    service, app = make_service(trainer=NoisyTrainer(rollouts=False))
    client = client_for(app)
    other = client.post("/api/runs", json=run_spec(rounds=1, designs=1)).json()["id"]
    assert wait_state(client, other)["state"] == "succeeded"
    c = client.get(f"/api/runs/{other}/archive").json()["candidates"][0]
    assert c["state"] == "succeeded"
    video = client.get(f"/api/candidates/{c['id']}").json()["video"]
    assert video["ok"] is False and "no rollout.npz or design.xml" in video["error"] and video["video_url"] is None
