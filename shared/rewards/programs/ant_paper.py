# ruff: noqa: F821 - `jp` is bound by the reward contract (shared/rewards/compile.py), never imported
"""Ant reward from the paper (Appendix D, "D2C reward functions"), transcribed term by term.

r = 2.2 tanh(v_x/3) + 0.7 exp(-4 (1-u_z)^2) + 0.5 (0.5 + 0.5 clip(u_z, 0, 1))
    - 0.15 tanh((v_y/1.5)^2) - 0.25 tanh((wx^2 + wy^2 + wz^2)/4^2) - 0.12 tanh(((z-0.75)/0.20)^2)
    - 0.10 tanh((v_z/1.5)^2) - 0.06 |a|^2 - 0.05 |a - a_prev|^2 - 0.05 (q_norm - 1)^2
"""


def compute_reward(obs, action, prev_action, dt, metrics):
    """Fast upright running: bounded forward speed and uprightness, penalties for drift, spin, bounce and effort."""
    vx = metrics["x_velocity"]
    vy = metrics["y_velocity"]
    vz = metrics["z_velocity"]
    up_z = metrics["up_z"]
    z = metrics["torso_height"]
    w = metrics["angular_velocity"]
    q_norm = metrics["quat_norm"]
    forward = 2.2 * jp.tanh(vx / 3.0)
    upright = 0.7 * jp.exp(-4.0 * (1.0 - up_z) ** 2)
    upright_bonus = 0.5 * (0.5 + 0.5 * jp.clip(up_z, 0.0, 1.0))
    lateral = -0.15 * jp.tanh((vy / 1.5) ** 2)
    spin = -0.25 * jp.tanh(jp.sum(w**2) / 4.0**2)
    height = -0.12 * jp.tanh(((z - 0.75) / 0.20) ** 2)
    bounce = -0.10 * jp.tanh((vz / 1.5) ** 2)
    ctrl = -0.06 * jp.sum(action**2)
    smooth = -0.05 * jp.sum((action - prev_action) ** 2)
    quat = -0.05 * (q_norm - 1.0) ** 2
    reward = forward + upright + upright_bonus + lateral + spin + height + bounce + ctrl + smooth + quat
    return reward, {"forward": forward, "upright": upright, "upright_bonus": upright_bonus, "lateral": lateral,
                    "spin": spin, "height": height, "bounce": bounce, "ctrl": ctrl, "smooth": smooth, "quat": quat}
