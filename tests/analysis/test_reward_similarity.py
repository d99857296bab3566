import math
from pathlib import Path

import numpy as np
import pytest

from services.orchestrator.analysis.reward_similarity import (
    canonical_signal,
    cosine,
    feature_vector,
    mean_over_tasks,
    similarity_matrix,
)

PROGRAMS = Path(__file__).resolve().parents[2] / "shared" / "rewards" / "programs"

STOCK = '''
def compute_reward(obs, action, prev_action, dt, metrics):
    forward = metrics["forward_reward"]
    healthy = metrics["healthy_reward"]
    ctrl = metrics["ctrl_cost"]
    reward = forward + healthy - ctrl
    return reward, {"forward": forward, "healthy": healthy, "ctrl": -ctrl}
'''

SHAPED = '''
W = 0.05

def compute_reward(obs, action, prev_action, dt, metrics):
    vx = metrics["x_velocity"]
    speed = 2.0 * jp.tanh(vx / 3.0)
    upright = jp.exp(-4.0 * (1.0 - metrics["up_z"]) ** 2)
    smooth = W * jp.sum((action - prev_action) ** 2)
    effort = -0.1 * jp.mean(action ** 2)
    back = jp.tanh(jp.maximum(-vx, 0.0))
    unused = jp.abs(metrics["torso_height"])
    reward = speed + upright - smooth + effort - 0.5 * back
    return reward, {"speed": speed, "height": unused}
'''

# SHAPED with every name changed (entry arguments, locals, constants) and the terms split differently.
RENAMED = '''
K = 0.05

def helper(m):
    return m["x_velocity"]

def compute_reward(o, a, pa, step, m):
    v = helper(m)
    s = 2.0 * jp.tanh(v / 3.0)
    u = jp.exp(-4.0 * (1.0 - m["up_z"]) ** 2)
    total = s + u
    total = total - K * jp.sum((a - pa) ** 2)
    total = total + -0.1 * jp.mean(a ** 2)
    total -= 0.5 * jp.tanh(jp.maximum(-v, 0.0))
    return total
'''


def test_stock_program_features_by_hand():
    assert feature_vector(STOCK) == {"motif:bonus": 2.0, "motif:penalty": 1.0, "signal:control_cost": 1.0,
                                     "signal:forward": 1.0, "signal:health": 1.0}


def test_shaped_program_features_by_hand():
    # vx is read twice (speed, back); `unused` never reaches the reward so torso_height and abs do not count.
    assert feature_vector(SHAPED) == {
        "signal:forward": 2.0, "signal:orientation": 1.0, "signal:smoothness": 1.0, "signal:control_cost": 1.0,
        "motif:tanh": 2.0, "motif:exp": 1.0, "motif:square": 3.0, "motif:clip": 1.0, "motif:backward": 1.0,
        "motif:bonus": 2.0, "motif:penalty": 3.0,
    }


def test_renaming_and_restructuring_give_cosine_one():
    assert feature_vector(RENAMED) == feature_vector(SHAPED)
    assert cosine(feature_vector(RENAMED), feature_vector(SHAPED)) == pytest.approx(1.0)


def test_aliases_collapse_onto_one_signal():
    template = 'def compute_reward(obs, action, prev_action, dt, metrics):\n    return jp.tanh(metrics["{}"])\n'
    vectors = [feature_vector(template.format(k)) for k in ("forward_reward", "x_velocity", "vx", "forward_velocity")]
    assert all(v == {"signal:forward": 1.0, "motif:tanh": 1.0, "motif:bonus": 1.0} for v in vectors)
    assert feature_vector(template.format("pitch")) == feature_vector(template.format("quat_norm"))


@pytest.mark.parametrize(("name", "signal"), [
    ("forward_reward", "forward"), ("x_velocity", "forward"), ("vx", "forward"), ("forward_velocity", "forward"),
    ("healthy_reward", "health"), ("alive_bonus", "health"), ("ctrl_cost", "control_cost"),
    ("y_velocity", "lateral"), ("z_velocity", "vertical_velocity"), ("torso_height", "height"), ("z", "height"),
    ("rootz", "height"), ("torso_z", "height"), ("up_z", "orientation"), ("quat_norm", "orientation"),
    ("pitch", "orientation"), ("roll", "orientation"), ("yaw", "orientation"), ("heading", "orientation"),
    ("torso_quat", "orientation"), ("pitch_rate", "angular_velocity"), ("heading_rate", "angular_velocity"),
    ("angular_velocity", "angular_velocity"), ("segment_angular_velocities", "angular_velocity"),
    ("joint_angles", "joint_angle"), ("joint_velocities", "joint_velocity"),
    ("foot_joint_velocities", "joint_velocity"), ("foot_contact", "contact"), ("cfrc_ext", "contact"),
    ("Some_New_Key", "some_new_key"),
])
def test_canonical_signals_of_every_task_metric(name, signal):
    assert canonical_signal(name) == signal


def test_velocity_vector_components():
    assert [canonical_signal("torso_velocity", i) for i in range(3)] == ["forward", "lateral", "vertical_velocity"]


def test_action_terms():
    control = 'def compute_reward(obs, action, prev_action, dt, metrics):\n    return -jp.sum(jp.square(action))\n'
    assert feature_vector(control) == {"signal:control_cost": 1.0, "motif:square": 1.0, "motif:penalty": 1.0}
    # a * a is a square too; a - a_prev is smoothness, not effort.
    product = 'def compute_reward(obs, action, prev_action, dt, metrics):\n    return -jp.sum(action * action)\n'
    assert feature_vector(product) == feature_vector(control)
    jerk = ('def compute_reward(obs, action, prev_action, dt, metrics):\n'
            '    d = action - prev_action\n    return -0.1 * jp.mean(d * d)\n')
    assert feature_vector(jerk) == {"signal:smoothness": 1.0, "motif:square": 1.0, "motif:penalty": 1.0}


def test_products_conditionals_and_obs():
    src = ('def compute_reward(obs, action, prev_action, dt, metrics):\n'
           '    up = metrics["up_z"]\n'
           '    gate = jp.where(up > 0.5, 1.0, 0.0)\n'
           '    return metrics["x_velocity"] * gate + jp.linalg.norm(obs)\n')
    assert feature_vector(src) == {"signal:forward": 1.0, "signal:orientation": 1.0, "signal:observation": 1.0,
                                   "motif:conditional": 2.0, "motif:product": 1.0, "motif:norm": 1.0,
                                   "motif:bonus": 2.0}


def test_obs_indices_map_through_the_task_layout():
    # Ant: obs[13:16] is the torso velocity (vx, vy, vz), obs[0] the torso height.
    src = 'def compute_reward(obs, action, prev_action, dt, metrics):\n    return obs[13] - 0.1 * obs[0] ** 2\n'
    assert feature_vector(src, task="ant") == {"signal:forward": 1.0, "signal:height": 1.0, "motif:square": 1.0,
                                               "motif:bonus": 1.0, "motif:penalty": 1.0}
    assert feature_vector(src) == {"signal:observation": 2.0, "motif:square": 1.0, "motif:bonus": 1.0,
                                   "motif:penalty": 1.0}


def test_shipped_programs_have_the_papers_motifs():
    hopper = feature_vector((PROGRAMS / "hopper_paper.py").read_text())
    # 2 s + s_target + h - 0.6 b - 0.5 t - 0.3 j - 0.08 c - 0.05 s_m - b_back: 3 bonuses, 6 penalties.
    assert hopper["motif:bonus"] == 3.0 and hopper["motif:penalty"] == 6.0
    assert hopper["signal:forward"] == 3.0 and hopper["motif:tanh"] == 6.0 and hopper["motif:backward"] == 1.0
    for task in ("ant", "half_cheetah", "hopper", "swimmer", "walker2d"):
        paper = feature_vector((PROGRAMS / f"{task}_paper.py").read_text())
        stock = feature_vector((PROGRAMS / f"{task}_stock.py").read_text())
        assert paper["signal:smoothness"] >= 1 and "signal:smoothness" not in stock
        assert 0.0 < cosine(paper, stock) < 0.6


def test_hand_computed_cosines():
    a = feature_vector('def compute_reward(obs, action, prev_action, dt, metrics):\n'
                       '    return jp.tanh(metrics["forward_reward"])\n')
    b = feature_vector(STOCK)
    # a = (forward 1, tanh 1, bonus 1); b = (forward 1, health 1, control_cost 1, bonus 2, penalty 1).
    assert cosine(a, b) == pytest.approx(3.0 / math.sqrt(3.0 * 8.0))
    assert cosine({"x": 3.0, "y": 4.0}, {"x": 4.0, "y": 3.0}) == pytest.approx(24.0 / 25.0)
    assert cosine({}, b) == 0.0 and cosine({"x": 0.0}, {"x": 1.0}) == 0.0


def test_bad_sources_are_refused_with_the_line():
    with pytest.raises(ValueError, match="line 2"):
        feature_vector("def compute_reward(obs, action, prev_action, dt, metrics):\n    return (\n")
    with pytest.raises(ValueError, match="no top-level function 'compute_reward'"):
        feature_vector("def a():\n    return 1\n\ndef b():\n    return 2\n")


def test_similarity_matrix_between_and_within_groups():
    tanh_fwd = 'def compute_reward(obs, action, prev_action, dt, metrics):\n    return jp.tanh(metrics["vx"])\n'
    labels, m = similarity_matrix({"stock": [STOCK], "shaped": [tanh_fwd, STOCK]})
    assert labels == ["stock", "shaped"]
    c = 3.0 / math.sqrt(24.0)  # cosine(tanh_fwd, STOCK) from the test above
    assert m[0, 0] == 1.0  # a single program
    assert m[1, 1] == pytest.approx(c)  # the one distinct pair
    assert m[0, 1] == m[1, 0] == pytest.approx((c + 1.0) / 2.0)
    with pytest.raises(ValueError, match="group 'empty'"):
        similarity_matrix({"empty": []})


def test_mean_over_tasks_aligns_labels():
    a = (["d2c", "eureka"], np.array([[1.0, 0.2], [0.2, 0.8]]))
    b = (["eureka", "d2c", "robomore"], np.array([[0.6, 0.4, 0.1], [0.4, 0.9, 0.3], [0.1, 0.3, 1.0]]))
    labels, m = mean_over_tasks({"ant": a, "hopper": b})
    assert labels == ["d2c", "eureka", "robomore"]
    assert m[0, 0] == pytest.approx(0.95) and m[0, 1] == pytest.approx(0.3) and m[1, 1] == pytest.approx(0.7)
    assert m[0, 2] == pytest.approx(0.3) and m[2, 2] == pytest.approx(1.0)  # only hopper has robomore
    _, only = mean_over_tasks([(["x"], np.array([[0.5]]))])
    assert only.tolist() == [[0.5]]
    with pytest.raises(ValueError, match="does not match"):
        mean_over_tasks([(["x", "y"], np.array([[1.0]]))])


def test_components_dict_and_recursion_are_read():
    via_dict = '''
def compute_reward(obs, action, prev_action, dt, metrics):
    comps = {}
    comps["fwd"] = jp.tanh(metrics["x_velocity"])
    comps["ctrl"] = -0.1 * jp.sum(action ** 2)
    return sum(comps.values()), comps
'''
    assert feature_vector(via_dict) == {"signal:forward": 1.0, "signal:control_cost": 1.0, "motif:tanh": 1.0,
                                        "motif:square": 1.0, "motif:bonus": 1.0, "motif:penalty": 1.0}
    # The checker rejects recursion; the features must still terminate (the recursive call is not inlined).
    recursive = '''
def h(x):
    return h(x) + jp.tanh(x)

def compute_reward(obs, action, prev_action, dt, metrics):
    return h(metrics["x_velocity"])
'''
    assert feature_vector(recursive) == {"signal:forward": 2.0, "motif:tanh": 1.0, "motif:bonus": 2.0}
