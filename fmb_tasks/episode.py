"""The one episode loop: the main job, the evaluation trials and the demo screening all run an
episode through ``run_episode``, and differ only in their hooks.

A policy here is anything with ``reset(env)`` and ``act(obs, step)`` returning one action
``(num_envs, action_dim)`` or a chunk ``(num_envs, horizon, action_dim)``, which is executed
step by step (``policies.base.Policy`` is one; the task layer does not import it). The
episode's metrics are the task's own running OE / MTA / TS (``info`` at the last step), the
single source of those numbers at run time.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch


class EpisodePolicy(Protocol):
    def reset(self, env: Any) -> None: ...

    def act(self, obs: Any, step: int) -> torch.Tensor: ...


# Called after every step with (step, action, obs, reward, terminated, truncated, info);
# a returned string ends the episode early and is reported as ``EpisodeRun.stopped``.
StepHook = Callable[[int, torch.Tensor, Any, Any, Any, Any, dict], str | None]
ResetHook = Callable[[Any, dict], None]


@dataclass
class EpisodeRun:
    steps: int
    success: bool
    ever_grasped: bool
    placed: bool
    spill_fraction: float
    orientation_error: float  # rad s
    max_tilt_deg: float
    trajectory_smoothness: float  # m^2 / s^6
    stopped: str | None = None  # why a hook ended the episode early
    info: dict[str, Any] = field(default_factory=dict, repr=False)  # the last step's info


def first(value: Any) -> Any:
    """Env 0's entry of a batched tensor, list or scalar, as a plain Python value."""
    if torch.is_tensor(value):
        return value.reshape(-1)[0].item()
    if isinstance(value, list | tuple):
        return value[0]
    return value


def run_episode(env: Any, policy: EpisodePolicy, max_steps: int, reset_kwargs: dict[str, Any],
                on_reset: ResetHook | None = None, on_step: StepHook | None = None,
                stop_on_termination: bool = False) -> EpisodeRun:
    """Reset ``env`` with ``reset_kwargs``, reset ``policy``, and step until ``max_steps``
    control steps, a hook's stop, or (with ``stop_on_termination``) the env's termination."""
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    obs, info = env.reset(**reset_kwargs)
    if on_reset is not None:
        on_reset(obs, info)
    policy.reset(env)
    step, stopped, ended = 0, None, False
    while step < max_steps and stopped is None and not ended:
        action = policy.act(obs, step)
        chunk = action if action.ndim == 3 else action[:, None]
        for k in range(chunk.shape[1]):
            obs, reward, terminated, truncated, info = env.step(chunk[:, k])
            if on_step is not None:
                stopped = on_step(step, chunk[:, k], obs, reward, terminated, truncated, info)
            step += 1
            ended = stop_on_termination and bool(torch.as_tensor(terminated).any())
            if stopped is not None or step >= max_steps or ended:
                break
    return EpisodeRun(
        steps=step, success=bool(first(info["success"])),
        ever_grasped=bool(first(info["ever_grasped"])), placed=bool(first(info["is_placed"])),
        spill_fraction=float(first(info["spill_fraction"])),
        orientation_error=float(first(info["orientation_error"])),
        max_tilt_deg=float(first(info["max_tilt_deg"])),
        trajectory_smoothness=float(first(info["trajectory_smoothness"])),
        stopped=stopped, info=info)


@contextmanager
def recorded(env: Any, out_dir: Path, name: str, trajectory: bool, video: bool,
             max_steps: int, source_type: str | None = None,
             source_desc: str | None = None) -> Iterator[Any]:
    """``env`` wrapped in ManiSkill's ``RecordEpisode`` writing ``out_dir/name.h5|json`` and
    ``out_dir/name.mp4``. The wrapper numbers videos from 0 in its folder, so it records into a
    private folder and the files are renamed into ``out_dir`` when the block ends (parallel
    workers may record into one ``out_dir``). The wrapped env is closed at the end."""
    from mani_skill.utils.wrappers.record import RecordEpisode

    out_dir = Path(out_dir)
    private = out_dir / f".{name}"
    wrapped = RecordEpisode(env, output_dir=str(private), save_trajectory=trajectory,
                            trajectory_name=name, save_video=video, video_fps=20,
                            max_steps_per_video=max_steps, source_type=source_type,
                            source_desc=source_desc)
    if trajectory:
        # Every task kwarg, not only those given to gym.make: the file rebuilds the same env.
        env_info = wrapped._json_data["env_info"]  # noqa: SLF001 - RecordEpisode's JSON header
        env_info["env_kwargs"] = {**env.unwrapped.task_kwargs(), **env_info["env_kwargs"]}
    try:
        yield wrapped
    finally:
        wrapped.close()
        for item in private.iterdir() if private.exists() else []:
            target = out_dir / (f"{name}.mp4" if item.suffix == ".mp4" else item.name)
            item.replace(target)
        shutil.rmtree(private, ignore_errors=True)
