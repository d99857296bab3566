# ruff: noqa: F821 - `jp` is bound by the reward contract (shared/rewards/compile.py), never imported
"""HalfCheetah reward from the paper (Appendix D, "D2C reward functions"), transcribed term by term.

r = r_speed + 0.4 r_upright + 0.25 r_pitch_rate - (0.05 e_ctrl + 0.02 e_smooth + 0.001 e_jvel + 0.001 e_jang)
with r_speed = 10 tanh(fwd exp(-(p/0.6)^2) / 10), r_upright = exp(-(p/0.5)^2),
r_pitch_rate = exp(-(pdot/2)^2), e_jang = mean(tanh(|theta|/1.5)^2).
The paper does not spell out e_ctrl, e_smooth and e_jvel; they are read with the notation of its other
rewards: e_ctrl = mean(a^2), e_smooth = mean((a - a_prev)^2), e_jvel = mean(joint_velocity^2).
"""


def compute_reward(obs, action, prev_action, dt, metrics):
    """Fast running that stays level: speed discounted by pitch, bonuses for a level, steady torso."""
    fwd = metrics["forward_reward"]
    pitch = metrics["pitch"]
    pitch_rate = metrics["pitch_rate"]
    r_speed = 10.0 * jp.tanh(fwd * jp.exp(-((pitch / 0.6) ** 2)) / 10.0)
    r_upright = jp.exp(-((pitch / 0.5) ** 2))
    r_pitch_rate = jp.exp(-((pitch_rate / 2.0) ** 2))
    e_ctrl = jp.mean(action**2)
    e_smooth = jp.mean((action - prev_action) ** 2)
    e_jvel = jp.mean(metrics["joint_velocities"] ** 2)
    e_jang = jp.mean(jp.tanh(jp.abs(metrics["joint_angles"]) / 1.5) ** 2)
    penalty = 0.05 * e_ctrl + 0.02 * e_smooth + 0.001 * e_jvel + 0.001 * e_jang
    reward = r_speed + 0.4 * r_upright + 0.25 * r_pitch_rate - penalty
    return reward, {"speed": r_speed, "upright": 0.4 * r_upright, "pitch_rate": 0.25 * r_pitch_rate,
                    "ctrl": -0.05 * e_ctrl, "smooth": -0.02 * e_smooth, "joint_velocity": -0.001 * e_jvel,
                    "joint_angle": -0.001 * e_jang}
