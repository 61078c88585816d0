"""FMB task suite: importing this package registers the environments with gymnasium.

    import gymnasium as gym
    import fmb_tasks  # noqa: F401  (registers FMB-CupTransport-v1)
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode="rgbd")

The registration imports neither ManiSkill nor SAPIEN: the task module loads when an env is
made (or when ``CupTransportEnv`` is first looked up here), so the light submodules (cups,
splits, language, metrics) import with numpy and trimesh alone.
"""

from typing import Any

from fmb_tasks.env_ids import ENV_ID, NO_LIQUID_ENV_ID
from fmb_tasks.registration import register_envs
from fmb_tasks.splits import EVAL_SPLITS, NUM_EVAL_CONFIGS, SPLITS, episode_config

register_envs()

__all__ = ["CupTransportEnv", "ENV_ID", "EVAL_SPLITS", "NO_LIQUID_ENV_ID", "NUM_EVAL_CONFIGS",
           "SPLITS", "episode_config"]


def __getattr__(name: str) -> Any:
    if name == "CupTransportEnv":
        from fmb_tasks.envs.cup_transport import CupTransportEnv

        return CupTransportEnv
    raise AttributeError(f"module 'fmb_tasks' has no attribute {name!r}")
