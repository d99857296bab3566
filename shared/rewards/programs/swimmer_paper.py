# ruff: noqa: F821 - `jp` is bound by the reward contract (shared/rewards/compile.py), never imported
"""Swimmer reward from the paper (Appendix D, "D2C reward functions"), transcribed term by term.

r = 2.2 r_fwd - 0.35 p_slip - 0.22 p_ang - 0.06 p_act - 0.10 p_smooth - 0.25 p_back
with r_fwd = tanh(fwd/1.5), p_slip = tanh((|v_y| / (|v_x| + 0.5)) / 0.6),
p_ang = tanh((0.6 w0^2 + 1.0 w1^2 + 1.2 w2^2) / 8), p_act = tanh(mean(a^2)/1),
p_smooth = tanh(mean((a - a_prev)^2)/0.5), p_back = tanh(max(-fwd, 0)/0.5).
w0..w2 are the absolute angular velocities of the front, mid and back segments.
"""


def compute_reward(obs, action, prev_action, dt, metrics):
    """Forward swimming with little sideways slip, calm segments and smooth strokes."""
    fwd = metrics["forward_reward"]
    vx = metrics["x_velocity"]
    vy = metrics["y_velocity"]
    w = metrics["segment_angular_velocities"]
    r_fwd = jp.tanh(fwd / 1.5)
    p_slip = jp.tanh((jp.abs(vy) / (jp.abs(vx) + 0.5)) / 0.6)
    p_ang = jp.tanh((0.6 * w[0] ** 2 + 1.0 * w[1] ** 2 + 1.2 * w[2] ** 2) / 8.0)
    p_act = jp.tanh(jp.mean(action**2) / 1.0)
    p_smooth = jp.tanh(jp.mean((action - prev_action) ** 2) / 0.5)
    p_back = jp.tanh(jp.maximum(-fwd, 0.0) / 0.5)
    reward = 2.2 * r_fwd - 0.35 * p_slip - 0.22 * p_ang - 0.06 * p_act - 0.10 * p_smooth - 0.25 * p_back
    return reward, {"forward": 2.2 * r_fwd, "slip": -0.35 * p_slip, "spin": -0.22 * p_ang, "act": -0.06 * p_act,
                    "smooth": -0.10 * p_smooth, "backward": -0.25 * p_back}
