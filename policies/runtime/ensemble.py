"""ACT-style temporal ensembling of overlapping action chunks.

Every chunk predicts actions for absolute control steps. For a step covered by several
chunks, the predictions are averaged with weights ``w_i = exp(-m * i)``, ``i = 0`` for the
oldest prediction (ACT's convention: with m > 0 older predictions weigh more, which damps
sudden changes). Positions and widths are averaged linearly, the two 6-D rotation columns
are averaged and re-orthonormalized, and the gripper width is snapped to open or closed so an
average never half-closes the hand.
"""

from __future__ import annotations

import math

import torch

from policies.data.action_repr import GRIP, GRIPPER_OPEN_WIDTH, ROT, orthonormalize_rot6d


def snap_gripper(actions: torch.Tensor) -> torch.Tensor:
    out = actions.clone()
    out[..., GRIP] = torch.where(actions[..., GRIP] >= 0.5 * GRIPPER_OPEN_WIDTH,
                                 GRIPPER_OPEN_WIDTH, 0.0)
    return out


def finalize(actions: torch.Tensor) -> torch.Tensor:
    """A proper rotation and a binary gripper, for any (averaged or raw) action."""
    out = snap_gripper(actions)
    out[..., ROT] = orthonormalize_rot6d(actions[..., ROT])
    return out


class TemporalEnsembler:
    """``add(chunk, start)`` a (B, H, D) chunk for steps start..start+H-1; ``action(step)`` the
    ensembled (B, D) action. ``enabled=False`` (the ablation) uses only the newest chunk."""

    def __init__(self, coefficient: float = 0.01, enabled: bool = True) -> None:
        self.coefficient = coefficient
        self.enabled = enabled
        self.reset()

    def reset(self) -> None:
        self._chunks: list[tuple[int, torch.Tensor]] = []  # (start step, chunk), oldest first

    def add(self, chunk: torch.Tensor, start: int) -> None:
        if chunk.ndim != 3:
            raise ValueError(f"chunk must be (num_envs, horizon, dim), got {tuple(chunk.shape)}")
        self._chunks.append((int(start), chunk.detach()))

    def covers(self, step: int) -> bool:
        return any(s <= step < s + c.shape[1] for s, c in self._chunks)

    def predictions(self, step: int) -> list[torch.Tensor]:
        """The (B, D) predictions for ``step``, oldest first."""
        return [c[:, step - s] for s, c in self._chunks if s <= step < s + c.shape[1]]

    def action(self, step: int) -> torch.Tensor:
        # Chunks that end before this step can no longer contribute.
        self._chunks = [(s, c) for s, c in self._chunks if s + c.shape[1] > step]
        preds = self.predictions(step)
        if not preds:
            raise RuntimeError(f"no chunk covers step {step}")
        if not self.enabled:
            return finalize(preds[-1])
        weights = torch.tensor([math.exp(-self.coefficient * i) for i in range(len(preds))])
        weights = (weights / weights.sum()).to(preds[0])
        mean = (torch.stack(preds) * weights.view(-1, 1, 1)).sum(0)
        return finalize(mean)
