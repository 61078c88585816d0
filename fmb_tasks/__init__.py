"""FMB task suite: importing this package registers the ManiSkill environments.

    import gymnasium as gym
    import fmb_tasks  # noqa: F401  (registers FMB-CupTransport-v1)
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="rgbd")
"""

from fmb_tasks.envs.cup_transport import ENV_ID, CupTransportEnv
from fmb_tasks.splits import EVAL_SPLITS, NUM_EVAL_CONFIGS, SPLITS, episode_config

__all__ = ["CupTransportEnv", "ENV_ID", "EVAL_SPLITS", "NUM_EVAL_CONFIGS", "SPLITS",
           "episode_config"]
