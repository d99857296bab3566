"""Fakes for the engine's ports: a trainer that scores designs by formula, and an offline gateway
whose answers a test can override per (role, phase, index, attempt)."""

from __future__ import annotations

import hashlib

from services.llm_gateway.offline.agent import OfflineTransport
from services.llm_gateway.transport import ProviderAnswer, TransportCall
from services.orchestrator.engine.ports import TrainingOutcome


class FakeTrainer:
    """S = 1000 * sum(params) + a small reward-dependent term; fails jobs whose id is listed."""

    def __init__(self, fail: set[str] | None = None):
        self.jobs = []
        self.fail = fail or set()

    def train(self, jobs):
        for job in jobs:
            self.jobs.append(job)
            if job.candidate_id in self.fail:
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=False, error="diverged")
                continue
            bonus = int(hashlib.sha256((job.reward_source or "").encode()).hexdigest()[:4], 16) % 100
            s = 1000.0 * sum(job.params) + bonus
            total = job.hyperparams().num_timesteps
            if job.stop_at_steps is not None and job.stop_at_steps < total:
                # A halving rung: S grows with the steps trained, so the rung's ranking is the full budget's.
                rung_s = s * job.stop_at_steps / total
                yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=rung_s, s_3d=1.1 * rung_s,
                                      env_steps=job.stop_at_steps, partial=True)
                continue
            yield TrainingOutcome(candidate_id=job.candidate_id, ok=True, s=s, s_3d=1.1 * s, env_steps=total,
                                  metrics={"forward_velocity": s / 1000, "episode_length": 400.0,
                                           "uprightness": 0.9, "control_energy": 3.0, "fall_rate": 0.1})


class RobustFakeTrainer(FakeTrainer):
    """FakeTrainer plus the robustness figures (services/orchestrator/trainers.robustness_metrics) by formula:
    a body keeps less of its S under perturbation the larger its first parameter; efficiency falls with S."""

    def train(self, jobs):
        by_id = {j.candidate_id: j for j in jobs}
        for outcome in super().train(jobs):
            job = by_id[outcome.candidate_id]
            if outcome.ok and job.robustness_profile() is not None:
                keep = 1.0 / (1.0 + 10 * abs(job.params[0]))
                perturbed = [outcome.s * keep * f for f in (0.8, 0.9, 1.0, 1.1)]
                p10 = 0.8 * outcome.s * keep * 1.03
                outcome.metrics.update({"robust_s_mean": sum(perturbed) / 4, "robust_s_p10": p10,
                                        "robustness": p10 / outcome.s, "robust_models": 4.0,
                                        "energy_per_metre": outcome.s / 100.0,
                                        **{f"robust_s_{i}": v for i, v in enumerate(perturbed)}})
            yield outcome


class ScriptedTransport:
    """The offline agents, except where `script[(role, phase, index_or_None, attempt)]` gives the text."""

    def __init__(self):
        self.offline = OfflineTransport()
        self.script: dict[tuple, str] = {}
        self.calls: list[TransportCall] = []

    def send(self, call: TransportCall) -> ProviderAnswer:
        self.calls.append(call)
        index = call.context.get("_index")
        for key in ((call.role, call.phase, index, call.attempt), (call.role, call.phase, None, call.attempt)):
            if key in self.script:
                return ProviderAnswer(text=self.script[key], model="offline")
        return self.offline.send(call)


class FakeRewardChecks:
    """Rejects programs that mention `bad_key` (as the sandbox rejects unknown metrics keys)."""

    def __init__(self):
        self.checked = 0

    def check(self, task, source):
        self.checked += 1
        return ["line 3: metrics key 'bad_key' is not documented"] if "bad_key" in source else None


