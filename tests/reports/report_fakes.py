"""Synthetic inputs for the report tests: stored runs trained by formula, and ExperimentResults built directly.

The experiment numbers are the paper's per-seed table (Ant, Swimmer) and cross-over means, so the
tables' values can be checked against the paper's own arithmetic.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from services.orchestrator.engine.ports import TrainingOutcome
from services.orchestrator.engine.records import CandidateRecord, CandidateState, RoundRecord
from services.orchestrator.experiments.results import ExperimentResults, Retraining, SearchResult
from services.orchestrator.experiments.spec import ExperimentSpec
from shared.rewards.programs import shipped_source
from shared.tasks import get_task


class FormulaTrainer:
    """S = 1000 * sum(params) + a reward-dependent term, with the metrics the analyses read."""

    def __init__(self, fail: set[str] | None = None):
        self.fail = fail or set()
        self.jobs = []

    def train(self, jobs):
        for job in jobs:
            self.jobs.append(job)
            if any(job.candidate_id.endswith(f) for f in self.fail):
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=False, error="diverged")
                continue
            bonus = int(hashlib.sha256((job.reward_source or "").encode()).hexdigest()[:4], 16) % 100
            s = 1000.0 * sum(job.params) + bonus
            metrics = {"score": s, "uprightness": 0.9, "fall_rate": 0.1, "energy_per_metre": 2.0,
                       "forward_velocity": s / 1000}
            if job.robustness_profile() is not None:  # the run's robustness evaluation, by formula too
                metrics.update(robust_metrics(s, job.params, 2.0 + bonus / 50))
            yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s, s_3d=1.1 * s, metrics=metrics)


def robust_metrics(s: float, params, per_metre: float, models: int = 4) -> dict[str, float]:
    """The figures services/orchestrator/trainers.robustness_metrics records: a body keeps a share of its S
    under perturbation that falls with its first parameter; its efficiency varies with the reward."""
    keep = 1.0 / (1.0 + abs(params[0]))
    perturbed = [s * keep * (0.8 + 0.1 * i) for i in range(models)]
    p10 = float(np.percentile(perturbed, 10))
    return {"robust_s_mean": float(np.mean(perturbed)), "robust_s_p10": p10, "robustness": p10 / s,
            "robust_models": float(models), "energy_per_metre": per_metre,
            **{f"robust_s_{i}": v for i, v in enumerate(perturbed)}}


def tiny_image(task: str, params) -> np.ndarray:
    """A stand-in renderer: a 30 x 40 image whose colour depends on the design (no GL needed)."""
    shade = int(1000 * sum(params)) % 255
    return np.full((30, 40, 3), shade, dtype=np.uint8)


# ---- experiments ---------------------------------------------------------------------------------
TASKS = ("ant", "swimmer")
SEEDS = (0, 1, 2)
DEFAULT_S = {"ant": (14886.0, 14500.0, 15200.0), "swimmer": (926.0, 900.0, 950.0)}
# The paper's per-seed normalised scores (Table "per_seed_scores").
NORMALISED = {
    ("ant", "d2c"): (3.08, 3.42, 3.03), ("ant", "eureka"): (0.91, 0.95, 0.96), ("ant", "bo"): (2.71, 2.18, 2.72),
    ("swimmer", "d2c"): (9.28, 9.47, 9.29), ("swimmer", "eureka"): (1.02, 0.97, 1.00),
    ("swimmer", "bo"): (0.55, 0.72, 0.60),
    ("ant", "zero_shot"): (2.5, 2.6, 2.4), ("swimmer", "zero_shot"): (7.0, 7.5, 7.2),
}
# The paper's cross-over means and stds (Table "design_reward_ablation").
CROSSOVER = {("ant", "default", "default"): (14886.0, 459.0), ("ant", "default", "d2c"): (17402.0, 1189.0),
             ("ant", "d2c", "default"): (42773.0, 2737.0), ("ant", "d2c", "d2c"): (47084.0, 1469.0),
             ("swimmer", "default", "default"): (926.0, 34.0), ("swimmer", "default", "d2c"): (904.0, 28.0),
             ("swimmer", "d2c", "default"): (9379.0, 61.0), ("swimmer", "d2c", "d2c"): (8639.0, 63.0)}
EUREKA_REWARD = '''def compute_reward(obs, action, prev_action, dt, metrics):
    """A speed-only reward with a control cost."""
    forward = metrics["forward_reward"]
    cost = 0.5 * jp.sum(jp.square(action))
    reward = forward - cost
    return reward, {"forward": forward, "cost": -cost}
'''
UNSAFE_REWARD = '''def compute_reward(obs, action, prev_action, dt, metrics):
    """</script><script>alert("x")</script> & <b>bold</b>"""
    forward = metrics["forward_reward"]
    return forward, {"forward": forward}
'''


def _repeats(mean: float, std: float) -> list[float]:
    """Three scores whose mean and sample std are exactly (mean, std)."""
    return [mean - std, mean, mean + std]


def experiment_results(methods=("d2c", "eureka", "bo", "zero_shot", "default"), reward_d2c: str | None = None
                       ) -> ExperimentResults:
    spec = ExperimentSpec(name="paper numbers", tasks=list(TASKS), methods=list(methods), seeds=list(SEEDS),
                          rounds=5, designs=4, rewards=4, budget="smoke", repeats=3)
    searches = []
    for task in TASKS:
        default_params = list(get_task(task).design_space.default)
        for method in [m.value for m in spec.methods]:
            for i, seed in enumerate(SEEDS):
                base = DEFAULT_S[task][i]
                factor = 1.0 if method == "default" else NORMALISED[(task, method)][i]
                best = base * factor
                rounds = 1 if method == "default" else 5
                # Best-so-far rises linearly to the final best, from min(Default, best) in round 1.
                start = min(base, best)
                per_round = [start + (best - start) * k / max(rounds - 1, 1) for k in range(rounds)]
                reward = {"d2c": reward_d2c or shipped_source(task, "paper"), "eureka": EUREKA_REWARD,
                          "zero_shot": shipped_source(task, "paper")}.get(method)
                searches.append(SearchResult(
                    task=task, method=method, seed=seed, run_id=f"exp1.{task}.{method}.s{seed}", state="succeeded",
                    best_candidate_id=f"exp1.{task}.{method}.s{seed}-best", best_s=best, best_s_3d=1.1 * best,
                    best_per_round=per_round, normalised=factor,
                    best_params=[p * (1 + 0.05 * i) for p in default_params], best_reward_source=reward,
                    candidates=rounds * 16 if method != "default" else 1))
    crossover = []
    for (task, morphology, reward), (mean, std) in CROSSOVER.items():
        scores = _repeats(mean, std)
        crossover.append(Retraining(task=task, kind="crossover", method=None, morphology=morphology, reward=reward,
                                    params=list(get_task(task).design_space.default), reward_source=None,
                                    seeds=[11, 12, 13], scores=scores, scores_3d=scores, mean=mean, std=std,
                                    search_seed=0))
    final = [Retraining(task="ant", kind="final", method="d2c", morphology="d2c", reward="d2c",
                        params=list(get_task("ant").design_space.default), reward_source=None, seeds=[1, 2, 3],
                        scores=[45000.0, 47000.0, None], scores_3d=[None, None, None], mean=46000.0, std=1414.2,
                        search_seed=0, normalised=3.1)]
    return ExperimentResults(experiment_id="exp1", spec=spec, searches=searches, final=final, crossover=crossover,
                             name="paper numbers", state="succeeded", stage="done")


def search_rounds(results: ExperimentResults) -> dict[str, list[RoundRecord]]:
    """Two rounds of four candidates per search, with the metrics hypervolume and the degenerate rate need.

    D2C searches get candidates spread over distance and stability; every other method's candidates
    sit on one point, and one BO candidate per search scores below 100 (degenerate)."""
    out = {}
    for s in results.searches:
        rounds = []
        for k in (1, 2):
            candidates = []
            for j in range(4):
                spread = s.method == "d2c"
                score = (s.best_s or 0.0) * ((j + 1) / 4 if spread else 0.5)
                if s.method == "bo" and j == 0:
                    score = 50.0
                metrics = {"score": score, "uprightness": (0.5 + 0.1 * j) if spread else 0.5, "fall_rate": 0.0,
                           "energy_per_metre": 2.0}
                candidates.append(CandidateRecord(candidate_id=f"{s.run_id}-r{k}-d{j}-w0", round=k, design_index=j,
                                                  reward_index=0, params=s.best_params or [],
                                                  state=CandidateState.SUCCEEDED, s=score, s_3d=score,
                                                  metrics=metrics))
            rounds.append(RoundRecord(round=k, candidates=candidates))
        out[s.run_id] = rounds
    return out


def write_png_check(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as image:
        image.load()
        return image.size
