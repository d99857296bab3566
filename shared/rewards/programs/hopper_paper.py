# ruff: noqa: F821 - `jp` is bound by the reward contract (shared/rewards/compile.py), never imported
"""Hopper reward from the paper (Appendix D, "D2C reward functions"), transcribed term by term.

r = 2.0 s + 1.0 s_target + 1.0 h - 0.6 b - 0.5 t - 0.3 j - 0.08 c - 0.05 s_m - 1.0 b_back
with s = tanh(v_x/2), s_target = tanh((v_x - 3)/2), h = clip((z - 0.7)/0.3, 0, 1) clip((0.2 - |theta|)/0.2, 0, 1),
b = tanh((v_z/1.5)^2), t = tanh((w_torso/6)^2), j = tanh(mean((w_joint/10)^2)), c = mean(a^2),
s_m = mean((a - a_prev)^2), b_back = tanh(max(-v_x, 0)/1). theta is the torso pitch, w_torso its rate.
"""


def compute_reward(obs, action, prev_action, dt, metrics):
    """Fast forward hopping held near a 3 m/s target while upright and tall, penalising bounce, spin and effort."""
    vx = metrics["x_velocity"]
    vz = metrics["z_velocity"]
    z = metrics["torso_height"]
    theta = metrics["pitch"]
    w_torso = metrics["pitch_rate"]
    s = jp.tanh(vx / 2.0)
    s_target = jp.tanh((vx - 3.0) / 2.0)
    h = jp.clip((z - 0.7) / 0.3, 0.0, 1.0) * jp.clip((0.2 - jp.abs(theta)) / 0.2, 0.0, 1.0)
    b = jp.tanh((vz / 1.5) ** 2)
    t = jp.tanh((w_torso / 6.0) ** 2)
    j = jp.tanh(jp.mean((metrics["joint_velocities"] / 10.0) ** 2))
    c = jp.mean(action**2)
    s_m = jp.mean((action - prev_action) ** 2)
    b_back = jp.tanh(jp.maximum(-vx, 0.0) / 1.0)
    reward = 2.0 * s + 1.0 * s_target + 1.0 * h - 0.6 * b - 0.5 * t - 0.3 * j - 0.08 * c - 0.05 * s_m - 1.0 * b_back
    return reward, {"speed": 2.0 * s, "target_speed": s_target, "healthy": h, "bounce": -0.6 * b,
                    "torso_spin": -0.5 * t, "joint_velocity": -0.3 * j, "ctrl": -0.08 * c, "smooth": -0.05 * s_m,
                    "backward": -1.0 * b_back}
