from shared.envs.codesign_env import REWARD_COMPONENT_PREFIX, SCORE_2D, SCORE_3D, CoDesignEnv

__all__ = ["CoDesignEnv", "REWARD_COMPONENT_PREFIX", "SCORE_2D", "SCORE_3D"]
