"""Inference wrapper: the next keyframe goal for the hierarchical policy's low level."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from policies.keyframe.dataset import GRIPPER_CLOSED, PHASES
from policies.keyframe.modeling_keyframe import KeyframePolicy, load_checkpoint


@dataclass(frozen=True)
class KeyframePrediction:
    pos: torch.Tensor  # (B, 3) world frame, m
    quat: torch.Tensor  # (B, 4) wxyz, world frame (SAPIEN convention)
    gripper_closed: torch.Tensor  # (B,) bool: the gripper state to reach at the keyframe

    def pose(self) -> torch.Tensor:
        """(B, 7) = pos + wxyz quat, the layout of ``obs["extra"]["tcp_pose"]``."""
        return torch.cat([self.pos, self.quat], -1)


def phase_id(phase: str | int) -> int:
    """``"before_grasp"`` / 0 -> 0 (predict the grasp), ``"after_grasp"`` / 1 -> 1 (place)."""
    if isinstance(phase, str):
        if phase not in PHASES:
            raise ValueError(f"unknown phase {phase!r}; valid phases: {', '.join(PHASES)}")
        return PHASES[phase]
    if int(phase) not in PHASES.values():
        raise ValueError(f"unknown phase {phase!r}; valid phases: {', '.join(PHASES)} "
                         f"(or their ids {sorted(PHASES.values())})")
    return int(phase)


class KeyframePredictor:
    """Wraps a trained :class:`KeyframePolicy` for use inside a rollout."""

    def __init__(self, model: KeyframePolicy) -> None:
        self.model = model.eval()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu") -> KeyframePredictor:
        model, _ = load_checkpoint(path, device)
        return cls(model)

    def predict(self, obs: dict[str, Any], phase: str | int) -> KeyframePrediction:
        """``obs``: the batched rgbd observation dict the env returns (tensors or arrays);
        ``phase``: before the grasp (-> grasp keyframe) or after it (-> place keyframe)."""
        out = self.model.predict(obs, phase_id(phase))
        return KeyframePrediction(pos=out["pos"], quat=out["quat"],
                                  gripper_closed=out["gripper"] == GRIPPER_CLOSED)
