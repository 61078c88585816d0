"""Run one episode of FMB-CupTransport-v1 with the scripted reference, record and score it."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import fmb_tasks  # noqa: F401  (registers the env)
from fmb_tasks import ENV_ID, metrics
from fmb_tasks.splits import check_split
from policies.scripted import ScriptedTransportPolicy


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


def _scalar(value: Any) -> Any:
    if torch.is_tensor(value):
        return value.reshape(-1)[0].item()
    if isinstance(value, list | tuple):
        return value[0]
    return value


def run_scripted_episode(split: str, config_index: int, seed: int, out_dir: Path | None = None,
                         obs_mode: str = "rgbd", video: bool = True,
                         env_kwargs: dict[str, Any] | None = None,
                         max_steps: int | None = None) -> EpisodeResult:
    """One scripted episode of ``split``'s config ``config_index``.

    With ``out_dir`` the episode is recorded with ManiSkill's ``RecordEpisode`` (trajectory .h5 +
    .json readable by ``python -m fmb_tasks.replay``, and an mp4 when ``video``).
    ``max_steps`` cuts the episode after that many control steps (the default runs the whole
    script plus a few settling steps); a cut episode is scored as it stands.
    """
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    check_split(split)
    env = gym.make(ENV_ID, split=split, obs_mode=obs_mode, control_mode="pd_ee_pose",
                   render_mode="rgb_array", **(env_kwargs or {}))
    name = f"{split}_cfg{config_index:02d}_seed{seed}"
    if out_dir is not None:
        from mani_skill.utils.wrappers.record import RecordEpisode

        env = RecordEpisode(env, output_dir=str(out_dir), save_trajectory=True,
                            trajectory_name=name, save_video=video, video_fps=20,
                            source_type="scripted", source_desc="policies.scripted waypoints")
    try:
        _, info = env.reset(seed=seed, options={"config_index": config_index})
        base = env.unwrapped
        policy = ScriptedTransportPolicy(control_dt=base.control_dt)
        policy.reset(env)
        tilts, tcps = [], []
        # A few steps past the script's end so the robot settles and success can be judged.
        num_steps = policy.num_steps + 10
        if max_steps is not None:
            num_steps = min(num_steps, max_steps)
        for step in range(num_steps):
            _, _, _, _, info = env.step(policy.act(min(step, policy.num_steps)))
            tilts.append(_scalar(info["tilt_rad"]))
            tcps.append(info["tcp_pos"][0].cpu().numpy())
        scores = metrics.episode_metrics(np.array(tilts), np.array(tcps), base.control_dt)
        config = base.episode_configs[0]
        result = EpisodeResult(
            split=split, config_index=config_index, seed=seed,
            success=bool(_scalar(info["success"])),
            ever_grasped=bool(_scalar(info["ever_grasped"])),
            spill_fraction=float(_scalar(info["spill_fraction"])),
            steps=len(tilts), instruction=config.instruction, cup_instance=config.cup_instance,
            scene=config.scene.name,
            video=str(Path(out_dir) / f"{name}.mp4") if out_dir is not None and video else None,
            trajectory=str(Path(out_dir) / f"{name}.h5") if out_dir is not None else None,
            **scores,
        )
    finally:
        env.close()
    if out_dir is not None and video:
        # RecordEpisode numbers its videos by episode; name it after the trajectory instead.
        numbered = Path(out_dir) / "0.mp4"
        if numbered.exists():
            numbered.replace(Path(out_dir) / f"{name}.mp4")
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
