def compute_reward(obs, action, prev_action, dt, metrics):
    """Stock Brax/Gym walker2d reward: forward velocity + survival bonus - control cost (0.001 * sum a^2)."""
    forward = metrics["forward_reward"]
    healthy = metrics["healthy_reward"]
    ctrl = metrics["ctrl_cost"]
    reward = forward + healthy - ctrl
    return reward, {"forward": forward, "healthy": healthy, "ctrl": -ctrl}
