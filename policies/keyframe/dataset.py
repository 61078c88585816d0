"""Keyframe training samples from recorded FMB demos (ManiSkill ``RecordEpisode`` files).

A demo file ``X.h5`` holds ``traj_<id>`` groups; ``X.json`` lists the episodes, each with the
FMB annotation ``"fmb": {"keyframes": [{"name": "grasp", "step", "tcp_pose"}, {"name":
"place", ...}], "instruction", "split", ...}``. ``step`` is the control step whose action first
carries the new gripper command. Samples pair an observation with the *next* keyframe:

* steps ``grasp_sample_steps`` of the episode (before the grasp) -> the grasp keyframe;
* steps ``grasp.step + k`` for ``k`` in ``place_sample_offsets`` (holding the cup) -> place.

Observations come from the file's ``obs`` group when the demo was recorded with rgbd
observations. A state-only demo (env states recorded, obs_mode "state") is re-rendered at just
those steps by restoring the env states into an rgbd env: the keyframe policy needs ~10 frames
per episode, so recording every frame's images would cost hundreds of times the storage.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from policies.data.dataset import demo_files
from policies.keyframe.configuration_keyframe import KeyframeConfig

KEYFRAME_NAMES = ("grasp", "place")
PHASE_BEFORE_GRASP = 0
PHASE_AFTER_GRASP = 1
PHASES = {"before_grasp": PHASE_BEFORE_GRASP, "after_grasp": PHASE_AFTER_GRASP}
GRIPPER_OPEN = 0  # class ids of the gripper state at a keyframe
GRIPPER_CLOSED = 1


@dataclass
class KeyframeSample:
    """One observation (unbatched arrays as stored in the h5) and its next keyframe."""

    obs: dict[str, Any]  # sensor_data / sensor_param / extra, per camera
    phase: int
    target_pos: np.ndarray  # (3,) world frame, m
    target_quat: np.ndarray  # (4,) wxyz, world frame
    gripper: int  # GRIPPER_OPEN / GRIPPER_CLOSED after the keyframe
    meta: dict[str, Any] = field(default_factory=dict)


def _episode_keyframes(episode: dict, source: str) -> dict[str, dict]:
    fmb = episode.get("fmb")
    keyframes = fmb.get("keyframes") if isinstance(fmb, dict) else None
    if not keyframes:
        raise ValueError(f"episode {episode.get('episode_id')} of {source} has no keyframe "
                         f"annotation (episode['fmb']['keyframes']); the keyframe policy trains "
                         f"only on demos annotated by the FMB demo generator")
    by_name = {k.get("name"): k for k in keyframes}
    missing = [n for n in KEYFRAME_NAMES if n not in by_name]
    if missing:
        raise ValueError(f"episode {episode.get('episode_id')} of {source} lacks keyframes "
                         f"{missing}; it has {sorted(map(str, by_name))}, needed "
                         f"{list(KEYFRAME_NAMES)}")
    for name in KEYFRAME_NAMES:
        pose = by_name[name].get("tcp_pose")
        if pose is None or len(pose) != 7 or "step" not in by_name[name]:
            raise ValueError(f"keyframe {name!r} of episode {episode.get('episode_id')} in "
                             f"{source} needs an int 'step' and a 7-value 'tcp_pose' "
                             f"(x, y, z, qw, qx, qy, qz)")
    return by_name


def sample_steps(keyframes: dict[str, dict], num_steps: int,
                 config: KeyframeConfig) -> list[tuple[int, str]]:
    """(observation step, target keyframe name) pairs of one episode with ``num_steps``
    actions (so observations 0..num_steps)."""
    grasp, place = int(keyframes["grasp"]["step"]), int(keyframes["place"]["step"])
    if not 0 < grasp < place <= num_steps:
        raise ValueError(f"keyframe steps must satisfy 0 < grasp ({grasp}) < place ({place}) "
                         f"<= episode length ({num_steps})")
    pairs = [(s, "grasp") for s in config.grasp_sample_steps if s < grasp]
    pairs += [(grasp + k, "place") for k in config.place_sample_offsets if grasp + k < place]
    return pairs


def _read_h5_obs(group: h5py.Group, steps: Sequence[int], cameras: Sequence[str]) -> list[dict]:
    obs = group["obs"]
    out = []
    for step in steps:
        item: dict[str, Any] = {"sensor_data": {}, "sensor_param": {}, "extra": {}}
        for cam in cameras:
            item["sensor_data"][cam] = {k: obs["sensor_data"][cam][k][step]
                                        for k in ("rgb", "depth")}
            item["sensor_param"][cam] = {k: obs["sensor_param"][cam][k][step]
                                         for k in ("intrinsic_cv", "extrinsic_cv")}
        item["extra"]["instruction_tokens"] = obs["extra"]["instruction_tokens"][step]
        item["extra"]["tcp_pose"] = obs["extra"]["tcp_pose"][step]
        item["agent"] = {"qpos": obs["agent"]["qpos"][step]}
        out.append(item)
    return out


class StateReplayRenderer:
    """Renders rgbd observations of recorded env states (one CPU env, reused across files).

    The env is built from the demo's ``env_info`` with ``obs_mode`` (rgbd, or e.g.
    "rgb+depth+position" to also get the renderer's positions); the liquid is not simulated
    (restoring a state needs no physics) unless it is drawn into the images."""

    def __init__(self, obs_mode: str = "rgbd") -> None:
        self.obs_mode = obs_mode
        self._env = None
        self._key: str | None = None

    def _ensure_env(self, env_info: dict) -> Any:
        import gymnasium as gym

        import fmb_tasks  # noqa: F401  (registers the env)

        kwargs = dict(env_info.get("env_kwargs", {}))
        kwargs["obs_mode"] = self.obs_mode
        kwargs.pop("render_mode", None)
        if not kwargs.get("liquid_in_sensors", False):
            kwargs["fluid"] = False
        key = json.dumps([env_info["env_id"], kwargs], sort_keys=True)
        if key != self._key:
            self.close()
            self._env = gym.make(env_info["env_id"], **kwargs)
            self._key = key
        return self._env

    def render(self, env_info: dict, episode: dict, group: h5py.Group,
               steps: Sequence[int]) -> list[dict]:
        from mani_skill.trajectory.utils import dict_to_list_of_dicts

        if "env_states" not in group:
            raise ValueError(f"{group.file.filename}:{group.name} has neither rgbd observations "
                             f"nor env_states to re-render them from")
        env = self._ensure_env(env_info)
        # The reset rebuilds the episode's scene (cup, platform, textures) before the state of
        # its actors is restored.
        reset_kwargs = dict(episode.get("reset_kwargs", {}))
        env.reset(**reset_kwargs)
        states = dict_to_list_of_dicts(group["env_states"])
        out = []
        for step in steps:
            env.unwrapped.set_state_dict(states[step])
            out.append(_first_env(env.unwrapped.get_obs()))
        return out

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env, self._key = None, None


def _first_env(tree: Any) -> Any:
    """Env 0 of a batched (nested dict of tensors) observation, as numpy."""
    if isinstance(tree, dict):
        return {k: _first_env(v) for k, v in tree.items()}
    return tree[0].cpu().numpy() if torch.is_tensor(tree) else np.asarray(tree)[0]


def load_demo_samples(h5_path: str | Path, config: KeyframeConfig,
                      renderer: StateReplayRenderer | None = None) -> list[KeyframeSample]:
    """All keyframe samples of one demo file (raises ValueError on unannotated episodes)."""
    h5_path = Path(h5_path)
    meta = json.loads(h5_path.with_suffix(".json").read_text())
    episodes = meta.get("episodes", [])
    samples: list[KeyframeSample] = []
    own_renderer = None
    with h5py.File(h5_path, "r") as f:
        for episode in episodes:
            keyframes = _episode_keyframes(episode, str(h5_path))
            group = f[f"traj_{episode['episode_id']}"]
            num_steps = int(group["actions"].shape[0])
            pairs = sample_steps(keyframes, num_steps, config)
            steps = [s for s, _ in pairs]
            has_images = "obs" in group and isinstance(group["obs"], h5py.Group) and \
                "sensor_data" in group["obs"]
            if has_images:
                observations = _read_h5_obs(group, steps, config.cameras)
            else:
                if renderer is None:
                    own_renderer = own_renderer or StateReplayRenderer()
                observations = (renderer or own_renderer).render(meta["env_info"], episode,
                                                                 group, steps)
            actions = np.asarray(group["actions"])
            fmb = episode["fmb"]
            for (step, name), obs in zip(pairs, observations):
                keyframe = keyframes[name]
                pose = np.asarray(keyframe["tcp_pose"], dtype=np.float32)
                # The keyframe's gripper state is the command its step switches to.
                command = actions[int(keyframe["step"]), -1]
                samples.append(KeyframeSample(
                    obs=_compact_obs(obs, config.cameras),
                    phase=PHASE_BEFORE_GRASP if name == "grasp" else PHASE_AFTER_GRASP,
                    target_pos=pose[:3], target_quat=pose[3:],
                    gripper=GRIPPER_CLOSED if command < 0 else GRIPPER_OPEN,
                    meta=dict(file=str(h5_path), episode_id=int(episode["episode_id"]),
                              step=int(step), keyframe=name, split=str(fmb.get("split", "")),
                              instruction=str(fmb.get("instruction", "")))))
    if own_renderer is not None:
        own_renderer.close()
    return samples


def _compact_obs(obs: dict, cameras: Sequence[str]) -> dict:
    """Only what the policy reads, as numpy arrays (rendered obs carry much more)."""
    return {
        "sensor_data": {c: {k: np.asarray(obs["sensor_data"][c][k]) for k in ("rgb", "depth")}
                        for c in cameras},
        "sensor_param": {c: {k: np.asarray(obs["sensor_param"][c][k], dtype=np.float32)
                             for k in ("intrinsic_cv", "extrinsic_cv")} for c in cameras},
        "extra": {"instruction_tokens": np.asarray(obs["extra"]["instruction_tokens"],
                                                   dtype=np.int64)},
    }


def load_samples(paths: str | Path | Iterable[str | Path],
                 config: KeyframeConfig) -> list[KeyframeSample]:
    renderer = StateReplayRenderer()
    try:
        return [s for f in demo_files(paths) for s in load_demo_samples(f, config, renderer)]
    finally:
        renderer.close()


def collate(samples: Sequence[KeyframeSample]) -> dict[str, Any]:
    """Stack samples into the batched layout the env returns, plus targets."""
    first = samples[0].obs

    def stack(get) -> torch.Tensor:
        return torch.as_tensor(np.stack([get(s.obs) for s in samples]))

    obs = {
        "sensor_data": {c: {k: stack(lambda o, c=c, k=k: o["sensor_data"][c][k])
                            for k in first["sensor_data"][c]} for c in first["sensor_data"]},
        "sensor_param": {c: {k: stack(lambda o, c=c, k=k: o["sensor_param"][c][k])
                             for k in first["sensor_param"][c]} for c in first["sensor_param"]},
        "extra": {"instruction_tokens": stack(lambda o: o["extra"]["instruction_tokens"])},
    }
    return {
        "obs": obs,
        "phase": torch.tensor([s.phase for s in samples], dtype=torch.long),
        "target_pos": torch.as_tensor(np.stack([s.target_pos for s in samples])),
        "target_quat": torch.as_tensor(np.stack([s.target_quat for s in samples])),
        "gripper": torch.tensor([s.gripper for s in samples], dtype=torch.long),
        "meta": [s.meta for s in samples],
    }
