"""Training, evaluation and checkpoints of the keyframe policy (library side of
``scripts/train_keyframe.py``)."""

from __future__ import annotations

import random
import tempfile
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.keyframe.configuration_keyframe import KeyframeConfig
from policies.keyframe.dataset import KeyframeSample, collate
from policies.keyframe.modeling_keyframe import POLICY_TYPE, KeyframePolicy
from policies.keyframe.rotation import rotation_error_deg
from policies.training.checkpoint import load_file
from policies.training.distributed import is_main_process
from policies.training.training import FitSettings, RunConfig, fit, seed_everything


@torch.no_grad()
def evaluate(model: KeyframePolicy, samples: Sequence[KeyframeSample],
             batch_size: int = 8) -> dict[str, dict[str, float]]:
    """Translation error (cm) of the final (stage two) and the coarse (stage one) estimate,
    rotation error (deg, geodesic) and gripper accuracy of the predicted keyframes, per demo
    split and keyframe (``"<split>/<keyframe>"``), per split, and over everything
    (``"all"``)."""
    was_training = model.training
    model.eval()
    rows: dict[str, list[tuple[float, float, float, float]]] = defaultdict(list)
    for start in range(0, len(samples), batch_size):
        chunk = samples[start:start + batch_size]
        batch = collate(chunk)
        out = model.predict(batch["obs"], batch["phase"])
        trans = torch.linalg.norm(out["pos"].cpu() - batch["target_pos"], dim=-1) * 100.0
        coarse = torch.linalg.norm(out["coarse_pos"].cpu() - batch["target_pos"], dim=-1) * 100.0
        rot = rotation_error_deg(out["quat"].cpu(), batch["target_quat"])
        grip = (out["gripper"].cpu() == batch["gripper"]).float()
        for sample, *row in zip(chunk, trans.tolist(), rot.tolist(), grip.tolist(),
                                coarse.tolist()):
            split = sample.meta.get("split") or "unknown"
            for key in (f"{split}/{sample.meta.get('keyframe')}", split, "all"):
                rows[key].append(tuple(row))
    model.train(was_training)
    names = ("translation_cm", "rotation_deg", "gripper_accuracy", "coarse_translation_cm")
    return {key: {**{name: float(np.mean([v[i] for v in values]))
                     for i, name in enumerate(names)}, "count": len(values)}
            for key, values in sorted(rows.items())}


def format_metrics(metrics: dict[str, dict[str, float]]) -> str:
    lines = [f"{'split/keyframe':<28} {'n':>4} {'coarse (cm)':>11} {'trans (cm)':>10} "
             f"{'rot (deg)':>10} {'grip':>6}"]
    for key, m in metrics.items():
        # Metrics saved before the coarse stage was reported have no coarse column.
        coarse = m.get("coarse_translation_cm", float("nan"))
        lines.append(f"{key:<28} {m['count']:>4d} {coarse:>11.2f} {m['translation_cm']:>10.2f} "
                     f"{m['rotation_deg']:>10.2f} {m['gripper_accuracy']:>6.2f}")
    return "\n".join(lines)


def split_by_episode(samples: Sequence[KeyframeSample], val_fraction: float, seed: int
                     ) -> tuple[list[KeyframeSample], list[KeyframeSample]]:
    """Hold out whole episodes (never frames of a training episode) for validation."""
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    episodes = sorted({(s.meta["file"], s.meta["episode_id"]) for s in samples})
    random.Random(seed).shuffle(episodes)
    count = int(round(val_fraction * len(episodes)))
    held = set(episodes[:count]) if len(episodes) > 1 else set()
    train = [s for s in samples if (s.meta["file"], s.meta["episode_id"]) not in held]
    val = [s for s in samples if (s.meta["file"], s.meta["episode_id"]) in held]
    return train, val


@dataclass
class TrainResult:
    model: KeyframePolicy
    losses: list[float]  # per optimisation step
    checkpoint: Path | None
    metrics: dict[str, dict[str, float]]


def train(config: KeyframeConfig, samples: Sequence[KeyframeSample], epochs: int, seed: int = 0,
          out_dir: str | Path | None = None, resume: str | Path | None = None,
          eval_samples: Sequence[KeyframeSample] = (), device: str = "cpu",
          progress: bool = False, log: Callable[[str], None] | None = None,
          grad_accumulation: int = 1) -> TrainResult:
    """Train on ``samples`` for ``epochs`` epochs with the shared loop
    (``policies.training.training.fit``, data-parallel under ``torchrun``); checkpoint after
    every epoch to ``out_dir/last.pt`` (config, weights, optimiser, step) and resume from
    ``resume``."""
    if not samples:
        raise ValueError("no training samples")
    seed_everything(seed)
    model = KeyframePolicy(config).to(device)
    if resume is not None:
        checkpoint = load_file(Path(resume))
        if KeyframeConfig.from_dict(checkpoint["config"]) != config:
            raise ValueError(f"{resume} was trained with config {checkpoint['config']['name']!r}"
                             f" with other values; resume needs the same config")
    total_steps = max(1, len(samples) // config.batch_size) * epochs
    settings = FitSettings(
        POLICY_TYPE, config.to_dict(), epochs, config.batch_size, config.lr,
        config.weight_decay, seed,
        warmup_steps=max(1, min(config.warmup_steps, total_steps // 10 or 1)),
        grad_clip=config.grad_clip, loss_fn=_keyframe_loss,
        resume_from=Path(resume) if resume is not None else None, progress=progress)
    with tempfile.TemporaryDirectory() as scratch:
        run = RunConfig(out=Path(out_dir) if out_dir is not None else Path(scratch),
                        save_every=1, device=device, grad_accumulation=grad_accumulation)
        result = fit(model, list(samples), collate, settings, run)
    losses = result["losses"]
    if log is not None and losses:
        log(f"{result['epochs']}/{epochs} epochs, {result['steps']} steps: last loss "
            f"{losses[-1]:.4f}")
    checkpoint_path = Path(result["checkpoint"]) if out_dir is not None and losses else None
    metrics = evaluate(model, eval_samples) if eval_samples else {}
    if checkpoint_path is not None and metrics and is_main_process():
        checkpoint = load_file(checkpoint_path)
        checkpoint["metrics"] = metrics
        torch.save(checkpoint, checkpoint_path)
    return TrainResult(model, losses, checkpoint_path, metrics)


def _keyframe_loss(model: KeyframePolicy, batch: dict[str, Any], generator: torch.Generator
                   ) -> dict[str, torch.Tensor]:
    terms = model.compute_loss(batch, augment=True, generator=generator)
    return {"loss": terms["total"], **{k: v for k, v in terms.items() if k != "total"}}
