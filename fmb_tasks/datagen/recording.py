"""Record an accepted execution as a ManiSkill trajectory file, with the training observations.

Screening runs the plan with observations switched off (``observations_off``) while an
``ExecutionRecord`` keeps the env state after every step, the liquid's only every
``fluid_state_every`` steps. Only an accepted execution is then rendered: each recorded state
is restored and the observation of the requested mode is taken (``render_observations``), so
no physics or liquid step runs twice and rejected executions cost no rendering.

``write_trajectory`` writes the layout of ManiSkill's ``RecordEpisode`` (``traj_0`` with
``obs``, ``actions``, ``terminated``, ``truncated``, ``success``, ``rewards``, ``env_states``;
a JSON with ``env_info``, ``source_type`` and ``episodes``), so ``ManiSkillTrajectoryDataset``
loads it and ``python -m fmb_tasks.replay`` replays it. Unlike ``RecordEpisode`` it compresses
env states too. Between liquid keyframes the ``fluid`` entries are zeros with
``fluid/stored == 0``, which the task's ``set_state_dict`` skips: a ``--use-env-states`` replay
then simulates the liquid from the last stored state, as the original run did.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

OBS_MODES = ("state", "state_dict", "rgbd", "pointcloud")
CAMERA_SIZES = (64, 128, 256)
# Datasets that hold images or the liquid: gzip after byte shuffling, one chunk per few steps.
_COMPRESSION = dict(compression="gzip", compression_opts=4, shuffle=True)


def check_obs_mode(obs_mode: str, camera_size: int) -> None:
    if obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs mode {obs_mode!r}; valid: {', '.join(OBS_MODES)}")
    if camera_size not in CAMERA_SIZES:
        raise ValueError(f"unsupported camera_size {camera_size}; valid: "
                         f"{', '.join(map(str, CAMERA_SIZES))}")


def _to_numpy(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    if torch.is_tensor(tree):
        return tree.detach().cpu().numpy()
    return np.asarray(tree)


def _first_env(tree: Any) -> Any:
    """Drop the batch dimension of a single-env (CPU) observation or state."""
    if isinstance(tree, dict):
        return {k: _first_env(v) for k, v in tree.items()}
    return tree[0]


def _stack(items: list[Any]) -> Any:
    if isinstance(items[0], dict):
        return {k: _stack([item[k] for item in items]) for k in items[0]}
    return np.stack(items)


@contextmanager
def observations_off(env) -> Iterator[None]:
    """Steps inside skip building observations (ManiSkill's ``"none"`` obs mode)."""
    from mani_skill.envs.utils.observations import parse_obs_mode_to_struct

    base = env.unwrapped
    # ManiSkill keeps no public setter; step() reads both the mode and its parsed struct.
    mode, struct = base._obs_mode, base.obs_mode_struct  # noqa: SLF001
    base._obs_mode, base.obs_mode_struct = "none", parse_obs_mode_to_struct("none")  # noqa: SLF001
    try:
        yield
    finally:
        base._obs_mode, base.obs_mode_struct = mode, struct  # noqa: SLF001


class ExecutionRecord:
    """Env states, actions and step results of one execution, in memory."""

    def __init__(self, env, fluid_state_every: int = 10) -> None:
        if fluid_state_every < 1:
            raise ValueError(f"fluid_state_every must be >= 1, got {fluid_state_every}")
        self.base = env.unwrapped
        self.fluid_state_every = fluid_state_every
        self.states: list[dict[str, Any]] = [self._state(0)]
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminated: list[bool] = []
        self.truncated: list[bool] = []
        self.success: list[bool] = []

    def _state(self, step: int) -> dict[str, Any]:
        with_fluid = step % self.fluid_state_every == 0
        return _first_env(_to_numpy(self.base.get_state_dict(include_fluid=with_fluid)))

    def add(self, action: Any, reward: Any, terminated: Any, truncated: Any,
            info: dict[str, Any]) -> None:
        self.actions.append(np.asarray(_to_numpy(action), np.float32).reshape(-1))
        self.rewards.append(float(np.asarray(_to_numpy(reward)).reshape(-1)[0]))
        self.terminated.append(bool(np.asarray(_to_numpy(terminated)).reshape(-1)[0]))
        self.truncated.append(bool(np.asarray(_to_numpy(truncated)).reshape(-1)[0]))
        self.success.append(bool(np.asarray(_to_numpy(info["success"])).reshape(-1)[0]))
        self.states.append(self._state(len(self.actions)))

    def finish(self) -> None:
        """Store the liquid in the last state too, so a replay ends on the recorded spill."""
        if "fluid" not in self.states[-1]:
            self.states[-1] = self._state(0)

    @property
    def num_steps(self) -> int:
        return len(self.actions)

    def stacked_states(self) -> dict[str, Any]:
        """(T + 1, ...) arrays; steps without the liquid hold zeros and ``fluid/stored == 0``."""
        template = next(s["fluid"] for s in self.states if "fluid" in s)
        blank = {k: np.zeros_like(v) for k, v in template.items()}
        full = []
        for state in self.states:
            if "fluid" not in state:
                state = {**state, "fluid": blank}
            full.append(state)
        return _stack(full)


def render_observations(env, states: list[dict[str, Any]]) -> Any:
    """The env's observation (its own obs mode) at each recorded state, stacked over time.

    The liquid is left out of the restored states: observations show it only with
    ``liquid_in_sensors``, which needs the liquid at every step (``fluid_state_every=1``)."""
    base = env.unwrapped
    if base.liquid_in_sensors and any("fluid" not in s for s in states):
        raise ValueError("liquid_in_sensors draws the liquid into the images: record the "
                         "liquid at every step (fluid_state_every=1)")
    observations = []
    for state in states:
        if not base.liquid_in_sensors:
            state = {k: v for k, v in state.items() if k != "fluid"}
        base.set_state_dict(_batch(state))
        observations.append(_first_env(_to_numpy(base.get_obs())))
    return _stack(observations)


def _batch(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _batch(v) for k, v in tree.items()}
    return torch.as_tensor(np.asarray(tree)[None])


def _write_tree(group: h5py.Group, name: str, data: Any, compress: bool) -> None:
    if isinstance(data, dict):
        sub = group.create_group(name, track_order=True)
        for key, value in data.items():
            _write_tree(sub, key, value, compress or key in ("rgb", "depth", "segmentation",
                                                             "pointcloud"))
        return
    data = np.asarray(data)
    if data.dtype == np.float64:
        data = data.astype(np.float32)
    if compress and data.ndim >= 1 and data.size > 0:
        chunk = (min(len(data), 16), *data.shape[1:])
        group.create_dataset(name, data=data, chunks=chunk, **_COMPRESSION)
    else:
        group.create_dataset(name, data=data)


def write_trajectory(path: Path, env, record: ExecutionRecord, observations: Any,
                     episode_info: dict[str, Any], source_type: str, source_desc: str) -> None:
    """``path`` (.h5) and its .json, written to temporary names and renamed, so a file that
    exists is complete. ``episode_info`` adds fields to the episode's JSON entry."""
    from mani_skill.utils.io_utils import dump_json
    from mani_skill.utils.wrappers.record import parse_env_info

    path = Path(path)
    json_path = path.with_suffix(".json")
    tmp_h5 = path.with_suffix(".tmp.h5")
    tmp_json = path.with_suffix(".tmp.json")
    with h5py.File(tmp_h5, "w") as f:
        group = f.create_group("traj_0", track_order=True)
        _write_tree(group, "obs", observations, compress=False)
        group.create_dataset("actions", data=np.stack(record.actions).astype(np.float32))
        group.create_dataset("terminated", data=np.array(record.terminated, bool))
        group.create_dataset("truncated", data=np.array(record.truncated, bool))
        group.create_dataset("success", data=np.array(record.success, bool))
        _write_tree(group, "env_states", record.stacked_states(), compress=True)
        group.create_dataset("rewards", data=np.array(record.rewards, np.float32))
    base = env.unwrapped
    env_info = parse_env_info(env)
    env_info["env_kwargs"] = {**base.task_kwargs(), **env_info["env_kwargs"]}
    meta = dict(env_info=env_info, source_type=source_type,
                source_desc=source_desc,
                episodes=[dict(episode_id=0, episode_seed=int(base._episode_seed[0]),  # noqa: SLF001
                               control_mode=base.control_mode,
                               elapsed_steps=record.num_steps,
                               success=bool(record.success[-1]), **episode_info)])
    dump_json(str(tmp_json), meta, indent=2)
    os.replace(tmp_h5, path)
    os.replace(tmp_json, json_path)


def observation_shapes(h5_path: Path) -> dict[str, tuple[tuple[int, ...], str]]:
    """``obs/...`` dataset paths of the first trajectory -> (shape, dtype)."""
    shapes: dict[str, tuple[tuple[int, ...], str]] = {}
    with h5py.File(h5_path, "r") as f:
        first = next(iter(f.values()))
        obs = first["obs"]
        if isinstance(obs, h5py.Dataset):
            return {"obs": (obs.shape, str(obs.dtype))}

        def visit(name: str, node: Any) -> None:
            if isinstance(node, h5py.Dataset):
                shapes[f"obs/{name}"] = (node.shape, str(node.dtype))

        obs.visititems(visit)
    return shapes

