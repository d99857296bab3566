def compute_reward(obs, action, prev_action, dt, metrics):
    """Stock Brax/Gym swimmer reward: forward velocity - control cost (1e-4 * sum(action**2))."""
    forward = metrics["forward_reward"]
    ctrl = metrics["ctrl_cost"]
    reward = forward - ctrl
    return reward, {"forward": forward, "ctrl": -ctrl}
