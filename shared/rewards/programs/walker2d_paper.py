# ruff: noqa: F821 - `jp` is bound by the reward contract (shared/rewards/compile.py), never imported
"""Walker2D reward from the paper (Appendix D, "D2C reward functions"), transcribed term by term.

r = 1.0 progress + 0.15 u h - 0.004 c - 0.0025 s_m - 0.02 p_r - 0.02 b - 0.0015 f
with progress = v_fwd tanh(0.6 u + 0.4 h), u = exp(-(p/0.6)^2), h = exp(-((z - 1.15)/0.35)^2),
c = mean(a^2), s_m = mean((a - a_prev)^2)/dt, p_r = (pdot/3)^2, b = (v_z/1.5)^2, f = mean(w_foot^2).
p is the torso pitch, pdot its rate, w_foot the two ankle joints' angular velocities.
"""


def compute_reward(obs, action, prev_action, dt, metrics):
    """Forward walking gated by an upright torso at standing height, with light effort and wobble penalties."""
    v_fwd = metrics["x_velocity"]
    p = metrics["pitch"]
    p_dot = metrics["pitch_rate"]
    z = metrics["torso_height"]
    vz = metrics["z_velocity"]
    u = jp.exp(-((p / 0.6) ** 2))
    h = jp.exp(-(((z - 1.15) / 0.35) ** 2))
    progress = v_fwd * jp.tanh(0.6 * u + 0.4 * h)
    c = jp.mean(action**2)
    s_m = jp.mean((action - prev_action) ** 2) / dt
    p_r = (p_dot / 3.0) ** 2
    b = (vz / 1.5) ** 2
    f = jp.mean(metrics["foot_joint_velocities"] ** 2)
    reward = 1.0 * progress + 0.15 * u * h - 0.004 * c - 0.0025 * s_m - 0.02 * p_r - 0.02 * b - 0.0015 * f
    return reward, {"progress": progress, "posture": 0.15 * u * h, "ctrl": -0.004 * c, "smooth": -0.0025 * s_m,
                    "pitch_rate": -0.02 * p_r, "bounce": -0.02 * b, "foot_velocity": -0.0015 * f}
