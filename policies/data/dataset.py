"""Read ManiSkill RecordEpisode demos (.h5 + .json) into training samples.

Each episode must be recorded with dict observations (``-o rgbd`` or ``state_dict``: the TCP
pose is read from ``obs/extra/tcp_pose``) and carry the demo generator's keyframes in its JSON
entry (``episodes[i]["fmb"]["keyframes"]``, a "grasp" and a "place" entry with the control
step and the world TCP pose). Per control step ``t`` (observation ``t`` is the one the action
of step ``t`` is chosen from):

- action ``a_t``: the TCP pose ``action_offset`` steps later (the pose the controller is to
  reach) in the 10-D representation, with the recorded gripper command as a width;
- proprio ``s_t``: the current TCP pose (10-D, with the measured finger opening) and qpos (9);
- goal ``g_t``: the grasp keyframe pose while ``t < grasp step``, then the place pose (9-D);
- instruction tokens (only when asked for: the instruction-conditioned LDP-only ablation):
  the recorded ``obs/extra/instruction_tokens`` (exactly what the env shows the policy at run
  time), else the JSON's ``fmb.instruction`` string tokenized by ``fmb_tasks.language``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from policies.data.action_repr import (
    check_action_frame,
    pose_to_9d,
    tcp_to_actions,
    to_goal_frame,
)

PROPRIO_DIM = 19
GOAL_DIM = 9
KEYFRAMES = ("grasp", "place")


@dataclass
class Episode:
    name: str
    actions: torch.Tensor  # (T, 10)
    proprio: torch.Tensor  # (T + 1, 19)
    goal: torch.Tensor  # (T + 1, 9)
    split: str = ""
    images: dict[str, torch.Tensor] = field(default_factory=dict)  # (T + 1, C, S, S) float16
    instruction_tokens: torch.Tensor | None = None  # (MAX_TOKENS,) int64, constant per episode

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def proprio_from_obs(tcp_pose: torch.Tensor, qpos: torch.Tensor) -> torch.Tensor:
    """(..., 7) TCP pose and (..., 9) Panda qpos -> (..., 19) proprioceptive state."""
    width = qpos[..., 7:9].sum(-1, keepdim=True)
    return torch.cat([pose_to_9d(tcp_pose), width, qpos], dim=-1).float()


def preprocess_images(rgb: torch.Tensor, depth: torch.Tensor | None, size: int) -> torch.Tensor:
    """Camera tensors (..., H, W, 3) uint8 and (..., H, W, 1) depth in mm -> (..., C, size,
    size) float: RGB in [0, 1] and, with depth, a 4th channel of depth in m / 2 (clipped to
    2 m). Training data and live observations go through this same function."""
    lead = rgb.shape[:-3]
    x = rgb.reshape(-1, *rgb.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0
    if depth is not None:
        d = depth.reshape(-1, *depth.shape[-3:]).permute(0, 3, 1, 2).float() / 1000.0
        x = torch.cat([x, (d / 2.0).clamp(0.0, 1.0)], dim=1)
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x, size=(size, size), mode="area")
    return x.reshape(*lead, x.shape[1], size, size)


def _keyframes(meta: dict, source: str) -> dict[str, dict]:
    fmb = meta.get("fmb")
    if not isinstance(fmb, dict) or "keyframes" not in fmb:
        raise ValueError(f"{source}: episode {meta.get('episode_id')} has no 'fmb' keyframes; "
                         f"low-level training needs demos from the FMB demo generator (each "
                         f"episode's JSON entry needs fmb.keyframes with {list(KEYFRAMES)})")
    found = {k["name"]: k for k in fmb["keyframes"]}
    missing = [k for k in KEYFRAMES if k not in found]
    if missing:
        raise ValueError(f"{source}: episode {meta.get('episode_id')} lacks keyframes "
                         f"{missing}; valid keyframe names: {list(KEYFRAMES)}")
    return found


def demo_files(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Demo ``.h5`` files: a file, or every ``*.h5`` with a ``.json`` beside it in a folder
    (not its sub-folders: the pipeline's per-episode ``episodes/`` copies would load twice)."""
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    files: list[Path] = []
    for item in map(Path, items):
        if item.is_dir():
            files += sorted(p for p in item.glob("*.h5") if p.with_suffix(".json").exists())
        elif item.suffix == ".h5" and item.is_file():
            files.append(item)
        else:
            raise FileNotFoundError(f"{item} is neither a demo .h5 file nor a folder of them")
    if not files:
        raise FileNotFoundError(f"no demo .h5 files (with their .json) in {items}")
    return files


def load_episodes(paths: list[Path] | Path, action_offset: int = 1, cameras: tuple[str, ...] = (),
                  input_size: int = 128, use_depth: bool = True,
                  splits: tuple[str, ...] | None = None,
                  instructions: bool = False) -> list[Episode]:
    """All episodes of the given files/folders; images only for the named ``cameras``;
    ``instructions``: also read each episode's instruction token ids (error if absent)."""
    if action_offset < 1:
        raise ValueError(f"action_offset must be >= 1 (a target ahead of the current pose), "
                         f"got {action_offset}")
    episodes = []
    for path in demo_files(paths):
        meta_path = path.with_suffix(".json")
        if not meta_path.is_file():
            raise FileNotFoundError(f"{path} has no episode metadata {meta_path}")
        meta = json.loads(meta_path.read_text())
        with h5py.File(path, "r") as f:
            for info in meta["episodes"]:
                split = info.get("fmb", {}).get("split", "")
                if splits is not None and split not in splits:
                    continue
                key = f"traj_{info['episode_id']}"
                episodes.append(_read_episode(f[key], info, f"{path}:{key}", action_offset,
                                              cameras, input_size, use_depth, split,
                                              instructions))
    if not episodes:
        raise ValueError(f"no episodes (splits={splits}) in {paths}")
    return episodes


def _read_episode(group: h5py.Group, info: dict, name: str, action_offset: int,
                  cameras: tuple[str, ...], input_size: int, use_depth: bool,
                  split: str, instructions: bool = False) -> Episode:
    keyframes = _keyframes(info, name)
    obs = group.get("obs")
    if not isinstance(obs, h5py.Group) or "extra" not in obs or "tcp_pose" not in obs["extra"]:
        raise ValueError(f"{name} has no obs/extra/tcp_pose: record or replay the demos with "
                         f"dict observations (python -m fmb_tasks.replay -o rgbd ...)")
    tcp = torch.as_tensor(obs["extra"]["tcp_pose"][:], dtype=torch.float32)  # (T+1, 7)
    qpos = torch.as_tensor(obs["agent"]["qpos"][:], dtype=torch.float32)
    commands = torch.as_tensor(group["actions"][:, -1], dtype=torch.float32)  # gripper last
    steps = commands.shape[0]
    target_index = torch.clamp(torch.arange(steps) + action_offset, max=steps)
    actions = tcp_to_actions(tcp[target_index], commands)
    grasp_step = int(keyframes["grasp"]["step"])
    poses = {k: pose_to_9d(torch.tensor(keyframes[k]["tcp_pose"], dtype=torch.float32))
             for k in KEYFRAMES}
    before = (torch.arange(steps + 1) < grasp_step)[:, None]
    goal = torch.where(before, poses["grasp"], poses["place"])
    images = {}
    for cam in cameras:
        if cam not in obs.get("sensor_data", {}):
            raise ValueError(f"{name} has no images of camera {cam!r}; record with -o rgbd")
        data = obs["sensor_data"][cam]
        rgb = torch.as_tensor(data["rgb"][:])
        depth = torch.as_tensor(data["depth"][:].astype(np.float32)) if use_depth else None
        images[cam] = preprocess_images(rgb, depth, input_size).half()
    tokens = _instruction_tokens(obs, info, name) if instructions else None
    return Episode(name=name, actions=actions, proprio=proprio_from_obs(tcp, qpos), goal=goal,
                   split=split, images=images, instruction_tokens=tokens)


def _instruction_tokens(obs: h5py.Group, info: dict, name: str) -> torch.Tensor:
    recorded = obs["extra"].get("instruction_tokens")
    if recorded is not None:
        # The instruction is fixed per episode; the first step's ids stand for all.
        return torch.as_tensor(recorded[0], dtype=torch.int64)
    text = info.get("fmb", {}).get("instruction")
    if not text:
        raise ValueError(f"{name} has neither obs/extra/instruction_tokens nor an "
                         f"fmb.instruction string: the instruction-conditioned policy "
                         f"(goal_source='instruction') needs one of them")
    from fmb_tasks.language import tokenize

    return torch.as_tensor(tokenize(text), dtype=torch.int64)


def action_chunks(episodes: list[Episode], horizon: int, action_frame: str = "world"
                  ) -> torch.Tensor:
    """Every chunk ``a_t .. a_{t+H-1}`` (N, H, 10), padded past the end with the last action
    (the robot holds its final pose); with ``action_frame="goal"`` each chunk is expressed in
    the frame of its first step's goal ``g_t``, as the policy sees it."""
    check_action_frame(action_frame)
    chunks = []
    for ep in episodes:
        idx = torch.clamp(torch.arange(ep.length)[:, None] + torch.arange(horizon)[None],
                          max=ep.length - 1)
        chunk = ep.actions[idx]
        if action_frame == "goal":
            chunk = to_goal_frame(chunk, ep.goal[: ep.length])
        chunks.append(chunk)
    return torch.cat(chunks)


def split_episodes(episodes: list[Episode], val_fraction: float,
                   seed: int) -> tuple[list[Episode], list[Episode]]:
    """Held-out episodes (whole demos, not chunks: neighbouring chunks overlap)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = int(round(val_fraction * len(episodes)))
    if val_fraction > 0 and len(episodes) > 1:
        n_val = max(1, n_val)
    val = [episodes[i] for i in order[:n_val]]
    train = [episodes[i] for i in order[n_val:]]
    return train, val


class ChunkDataset(Dataset):
    """Per control step: image history, proprio history, goal and the action chunk ahead."""

    def __init__(self, episodes: list[Episode], horizon: int, n_obs_steps: int,
                 proprio_history: int) -> None:
        self.episodes = episodes
        self.horizon, self.n_obs_steps, self.proprio_history = horizon, n_obs_steps, proprio_history
        self.index = [(e, t) for e, ep in enumerate(episodes) for t in range(ep.length)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        e, t = self.index[i]
        ep = self.episodes[e]
        # Histories before the first step repeat the first observation, as at run time.
        img_idx = torch.clamp(torch.arange(t - self.n_obs_steps + 1, t + 1), min=0)
        prop_idx = torch.clamp(torch.arange(t - self.proprio_history + 1, t + 1), min=0)
        act_idx = torch.clamp(torch.arange(t, t + self.horizon), max=ep.length - 1)
        item = {"proprio": ep.proprio[prop_idx], "goal": ep.goal[t], "actions": ep.actions[act_idx]}
        if ep.instruction_tokens is not None:
            item["instruction_tokens"] = ep.instruction_tokens
        for cam, frames in ep.images.items():
            item[f"image.{cam}"] = frames[img_idx].float()
        return item
