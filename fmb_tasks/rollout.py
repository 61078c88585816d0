"""Run one recorded episode of FMB-CupTransport-v1 with a policy and score it (the main job)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

import fmb_tasks  # noqa: F401  (registers the env)
from fmb_tasks import ENV_ID
from fmb_tasks.episode import EpisodePolicy, recorded, run_episode
from fmb_tasks.splits import check_split

SETTLE_STEPS = 10  # past a scripted policy's last waypoint, so success can be judged at rest


@dataclass(frozen=True)
class EpisodeResult:
    split: str
    config_index: int
    seed: int
    success: bool
    ever_grasped: bool
    spill_fraction: float
    orientation_error: float
    max_tilt_deg: float
    trajectory_smoothness: float
    steps: int
    instruction: str
    cup_instance: str
    scene: str
    video: str | None
    trajectory: str | None

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def record_episode(policy: EpisodePolicy, split: str, config_index: int, seed: int,
                   out_dir: Path | None = None, obs_mode: str = "rgbd", video: bool = True,
                   env_kwargs: dict[str, Any] | None = None,
                   max_steps: int | None = None) -> EpisodeResult:
    """One episode of ``split``'s config ``config_index`` with ``policy``.

    With ``out_dir`` the episode is recorded with ManiSkill's ``RecordEpisode`` (trajectory .h5 +
    .json readable by ``python -m fmb_tasks.replay``, and an mp4 when ``video``) and scored in
    ``<name>.metrics.json``. A policy with ``num_steps`` (the scripted reference) runs that many
    steps plus a few to settle; ``max_steps`` cuts the episode earlier, scored as it stands.
    """
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    check_split(split)
    env = gym.make(ENV_ID, split=split, obs_mode=obs_mode, control_mode=policy.control_mode,
                   render_mode="rgb_array", **(env_kwargs or {}))
    name = f"{split}_cfg{config_index:02d}_seed{seed}"
    limit = max_steps or env.spec.max_episode_steps or 300

    def settle(step: int, *_: Any) -> str | None:
        scripted_end = getattr(policy, "num_steps", None)
        if scripted_end is not None and step + 1 >= scripted_end + SETTLE_STEPS:
            return "script finished"
        return None

    episode = dict(max_steps=limit, reset_kwargs=dict(seed=seed,
                                                      options={"config_index": config_index}),
                   on_step=settle)
    if out_dir is not None:
        with recorded(env, Path(out_dir), name, trajectory=True, video=video, max_steps=limit,
                      source_type=getattr(policy, "name", None),
                      source_desc=type(policy).__name__) as wrapped:
            run = run_episode(wrapped, policy, **episode)
            config = wrapped.unwrapped.episode_configs[0]
    else:
        try:
            run = run_episode(env, policy, **episode)
            config = env.unwrapped.episode_configs[0]
        finally:
            env.close()
    result = EpisodeResult(
        split=split, config_index=config_index, seed=seed, success=run.success,
        ever_grasped=run.ever_grasped, spill_fraction=run.spill_fraction,
        orientation_error=run.orientation_error, max_tilt_deg=run.max_tilt_deg,
        trajectory_smoothness=run.trajectory_smoothness, steps=run.steps,
        instruction=config.instruction, cup_instance=config.cup_instance,
        scene=config.scene.name,
        video=str(Path(out_dir) / f"{name}.mp4") if out_dir is not None and video else None,
        trajectory=str(Path(out_dir) / f"{name}.h5") if out_dir is not None else None)
    if out_dir is not None:
        (Path(out_dir) / f"{name}.metrics.json").write_text(json.dumps(result.to_json(),
                                                                       indent=2))
    return result


def markdown_table(results: list[EpisodeResult]) -> str:
    lines = ["| split | config | cup | success | spill | OE (rad*s) | MTA (deg) | TS (m^2/s^6) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.split} | {r.config_index} | {r.cup_instance} | {r.success} | "
                     f"{r.spill_fraction:.3f} | {r.orientation_error:.3f} | "
                     f"{r.max_tilt_deg:.2f} | {r.trajectory_smoothness:.2f} |")
    return "\n".join(lines)
