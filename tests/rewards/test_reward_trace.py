"""Layer 3's checks, run in this process on benign-but-broken programs (the dry-run child runs exactly these
functions; the process isolation itself is tested in test_reward_dry_run.py). Errors must point at the
user's line, not at JAX internals."""

from __future__ import annotations

import numpy as np
import pytest

from shared.rewards.compile import compile_reward
from shared.rewards.contract import ContractShapes
from shared.rewards.limits import CheckLimits
from shared.rewards.programs import VARIANTS, shipped_source
from shared.rewards.report import KIND_STAGE, Kind, Stage
from shared.rewards.trace import dry_checks, trace_check
from shared.rewards.trajectory import Trajectory
from shared.tasks import TASK_NAMES, get_task

H = "def compute_reward(obs, action, prev_action, dt, metrics):\n"
FILENAME = "<reward:test>"
ANT = ContractShapes.of(get_task("ant"))

# (id, source, kind, line): what tracing with the ant's shapes must report
BROKEN = [
    ("vector_reward", H + "    return obs[:3] * 2.0, {}\n", Kind.WRONG_SHAPE, 2),
    ("keepdims_reward", H + "    return jp.sum(action, keepdims=True), {}\n", Kind.WRONG_SHAPE, 2),
    ("list_components", H + "    r = obs[0]\n    return r, [r]\n", Kind.BAD_COMPONENTS, 3),
    ("three_items", H + "    return obs[0], {}, 1.0\n", Kind.BAD_RETURN, 2),
    ("returns_none", H + "    x = obs[0]\n    return None\n", Kind.BAD_RETURN, 3),
    ("returns_dict", H + "    return {'r': obs[0]}\n", Kind.BAD_RETURN, 2),
    ("vector_component", H + "    return obs[0], {'a': action}\n", Kind.WRONG_SHAPE, 2),
    ("string_component", H + "    return obs[0], {'s': 'fast'}\n", Kind.BAD_COMPONENTS, 2),
    ("nested_component", H + "    return obs[0], {'d': {'x': obs[1]}}\n", Kind.BAD_COMPONENTS, 2),
    ("int_key", H + "    return obs[0], {3: obs[1]}\n", Kind.BAD_COMPONENTS, 2),
    ("reserved_key", H + "    return obs[0], {'nonfinite': obs[1]}\n", Kind.BAD_COMPONENTS, 2),
    ("broadcast_error", H + "    v = obs[13:16]\n    x = v + action[:2]\n    return jp.sum(x), {}\n",
     Kind.SHAPE_ERROR, 3),
    ("matmul_error", H + "    return obs[:3] @ action[:2], {}\n", Kind.SHAPE_ERROR, 2),
    ("if_on_array", H + "    if metrics['x_velocity'] > 0:\n        return 1.0, {}\n    return 0.0, {}\n",
     Kind.PYTHON_CONTROL_FLOW, 2),
    ("float_of_array", H + "    return float(obs[0]), {}\n", Kind.PYTHON_CONTROL_FLOW, 2),
    ("raise_at_trace", H + "    x = obs[0]\n    y = {}['missing']\n    return x, {}\n", Kind.EXCEPTION, 3),
    ("computed_huge_alloc", H + "    n = obs.shape[0] * 10000\n    x = jp.zeros((n, n))\n    return jp.sum(x), {}\n",
     Kind.ALLOCATION_TOO_LARGE, 3),
    ("debug_print_in_jaxpr", H + "    jax.debug.print('{}', obs[0])\n    return obs[0], {}\n", Kind.HOST_CALLBACK, 2),
    ("helper_error", "def _dot(x):\n    return x[:3] @ x[:2]\n\n\n" + H + "    return _dot(obs), {}\n",
     Kind.SHAPE_ERROR, 2),
]


@pytest.mark.parametrize("source, kind, line", [b[1:] for b in BROKEN], ids=[b[0] for b in BROKEN])
def test_tracing_reports_the_contract_violation_at_the_users_line(source, kind, line):
    report = trace_check(compile_reward(source, FILENAME), source, FILENAME, ANT, CheckLimits())
    assert report is not None, "the program should have been rejected"
    assert (report.ok, report.stage, report.kind) == (False, Stage.DRY_RUN, kind), report.feedback_text()
    assert report.kind in KIND_STAGE[Stage.DRY_RUN]
    assert report.line == line and report.source_line == source.splitlines()[line - 1], report.feedback_text()
    assert "site-packages" not in report.message and "jax/_src" not in report.message
    assert report.hint


def test_shape_error_message_quotes_the_shapes():
    source = H + "    v = obs[13:16]\n    x = v + action[:2]\n    return jp.sum(x), {}\n"
    report = trace_check(compile_reward(source, FILENAME), source, FILENAME, ANT, CheckLimits())
    assert report.message.startswith("line 3: TypeError while tracing: add got incompatible shapes for broadcasting")
    assert "(3,), (2,)" in report.message and "(27,)" in report.hint


def test_equation_limit_bounds_trace_time_work():
    source = H + "    r = obs[0]\n    for i in range(40):\n        r = r + jp.tanh(r)\n    return r, {}\n"
    fn = compile_reward(source, FILENAME)
    assert trace_check(fn, source, FILENAME, ANT, CheckLimits()) is None
    report = trace_check(fn, source, FILENAME, ANT, CheckLimits(max_jaxpr_equations=50))
    assert report.kind is Kind.TOO_COMPLEX and "more than 50 operations" in report.message


@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("variant", VARIANTS)
def test_shipped_programs_trace_with_their_tasks_real_shapes(task, variant):
    source = shipped_source(task, variant)
    shapes = ContractShapes.of(get_task(task))
    assert trace_check(compile_reward(source, FILENAME), source, FILENAME, shapes, CheckLimits()) is None


def synthetic_trajectory(shapes: ContractShapes, n: int = 12) -> Trajectory:
    """A small fake rollout with the task's shapes (no physics): x_velocity runs from -1 to 1."""
    rng = np.random.default_rng(0)
    metrics = {k: rng.normal(size=(n, *s)).astype(np.float32) for k, s in shapes.metrics.items()}
    metrics["x_velocity"] = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    return Trajectory(obs=rng.normal(size=(n, shapes.obs_size)).astype(np.float32),
                      action=rng.uniform(-1, 1, size=(n, shapes.action_size)).astype(np.float32),
                      prev_action=rng.uniform(-1, 1, size=(n, shapes.action_size)).astype(np.float32),
                      metrics=metrics, step=np.arange(1, n + 1), env=np.zeros(n, dtype=int), dt=shapes.dt)


def test_nan_reward_is_located_at_the_operation_that_produces_it():
    # Line 2 makes a NaN that jp.where discards; line 4's log of a negative number reaches the reward.
    source = (H + "    safe = jp.where(obs[0] > 1e9, jp.sqrt(obs[0] - 1e9), 0.0)\n"
              "    v = metrics['x_velocity']\n"
              "    bad = jp.log(v)\n"
              "    return safe + bad, {'speed': v}\n")
    report = dry_checks(source, FILENAME, ANT, CheckLimits(), synthetic_trajectory(ANT))
    assert (report.stage, report.kind) == (Stage.DRY_RUN, Kind.NON_FINITE_REWARD), report.feedback_text()
    assert report.line == 4 and report.source_line == "    bad = jp.log(v)"
    assert "the reward is nan at 6 of 12 rollout samples (first: step 1 of env 0)" in report.message
    assert "first appears in `log` at line 4" in report.message and "eps" in report.hint
    assert report.details["sample_metrics"]["x_velocity"] == -1.0


def test_non_finite_component_is_rejected_and_named():
    source = H + "    v = metrics['x_velocity']\n    return jp.tanh(v), {'ratio': 1.0 / (v - v)}\n"
    report = dry_checks(source, FILENAME, ANT, CheckLimits(), synthetic_trajectory(ANT))
    assert report.kind is Kind.NON_FINITE_COMPONENT and report.line == 3
    assert report.message.startswith("reward_components['ratio'] is ")
    assert report.details["non_finite_components"] == ["ratio"]


def test_finite_program_passes_with_statistics():
    source = H + "    v = metrics['x_velocity']\n    return 2.0 * v, {'speed': v}\n"
    report = dry_checks(source, FILENAME, ANT, CheckLimits(), synthetic_trajectory(ANT))
    assert report.ok and report.kind is Kind.PASSED and report.complete
    assert report.details["samples"] == 12
    assert report.details["reward"] == {"mean": 0.0, "min": -2.0, "max": 2.0}
    assert report.details["components"]["speed"]["max"] == 1.0
