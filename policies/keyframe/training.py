"""Training, evaluation and checkpoints of the keyframe policy (library side of
``scripts/train_keyframe.py``)."""

from __future__ import annotations

import math
import random
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.common.checkpoint import is_pretrained_folder, load_file, read_pretrained
from policies.keyframe.configuration_keyframe import KeyframeConfig
from policies.keyframe.dataset import KeyframeSample, collate
from policies.keyframe.modeling_keyframe import KeyframePolicy
from policies.keyframe.rotation import rotation_error_deg

POLICY_TYPE = "keyframe"


def seed_everything(seed: int) -> torch.Generator:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def make_optimizer(model: KeyframePolicy, total_steps: int
                   ) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    cfg = model.config
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    warmup = max(1, min(cfg.warmup_steps, total_steps // 10 or 1))

    def schedule(step: int) -> float:
        # Linear warm-up, then cosine decay to zero at the last step.
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total_steps - warmup))
        return 0.5 * (1 + math.cos(math.pi * progress))

    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)


def save_checkpoint(path: str | Path, model: KeyframePolicy,
                    optimizer: torch.optim.Optimizer | None = None,
                    scheduler: Any | None = None, **extra: Any) -> Path:
    """Everything needed to rebuild the model (its config) and to resume its training."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"policy_type": POLICY_TYPE, "config": model.config.to_dict(),
               "model": model.state_dict(), **extra}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        payload["scheduler"] = scheduler.state_dict()
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint behind
    return path


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu"
                    ) -> tuple[KeyframePolicy, dict[str, Any]]:
    path = Path(path)
    checkpoint = read_pretrained(path) if is_pretrained_folder(path) else load_file(path)
    kind = checkpoint.get("policy_type") if isinstance(checkpoint, dict) else None
    if kind != POLICY_TYPE:
        raise ValueError(f"{path} holds policy type {kind!r}, not {POLICY_TYPE!r}")
    model = KeyframePolicy(KeyframeConfig.from_dict(checkpoint["config"])).to(device)
    model.load_state_dict(checkpoint["model"])
    model.eval()
    return model, checkpoint


@torch.no_grad()
def evaluate(model: KeyframePolicy, samples: Sequence[KeyframeSample],
             batch_size: int = 8) -> dict[str, dict[str, float]]:
    """Translation error (cm), rotation error (deg, geodesic) and gripper accuracy of the
    predicted keyframes, per demo split and keyframe (``"<split>/<keyframe>"``), per split,
    and over everything (``"all"``)."""
    was_training = model.training
    model.eval()
    rows: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    for start in range(0, len(samples), batch_size):
        chunk = samples[start:start + batch_size]
        batch = collate(chunk)
        out = model.predict(batch["obs"], batch["phase"])
        trans = torch.linalg.norm(out["pos"].cpu() - batch["target_pos"], dim=-1) * 100.0
        rot = rotation_error_deg(out["quat"].cpu(), batch["target_quat"])
        grip = (out["gripper"].cpu() == batch["gripper"]).float()
        for sample, t, r, g in zip(chunk, trans.tolist(), rot.tolist(), grip.tolist()):
            split = sample.meta.get("split") or "unknown"
            for key in (f"{split}/{sample.meta.get('keyframe')}", split, "all"):
                rows[key].append((t, r, g))
    model.train(was_training)
    return {key: {"translation_cm": float(np.mean([v[0] for v in values])),
                  "rotation_deg": float(np.mean([v[1] for v in values])),
                  "gripper_accuracy": float(np.mean([v[2] for v in values])),
                  "count": len(values)}
            for key, values in sorted(rows.items())}


def format_metrics(metrics: dict[str, dict[str, float]]) -> str:
    lines = [f"{'split/keyframe':<28} {'n':>4} {'trans (cm)':>10} {'rot (deg)':>10} {'grip':>6}"]
    for key, m in metrics.items():
        lines.append(f"{key:<28} {m['count']:>4d} {m['translation_cm']:>10.2f} "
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
          progress: bool = False, log: Callable[[str], None] | None = None) -> TrainResult:
    """Train on ``samples`` for ``epochs`` epochs; checkpoint after every epoch to
    ``out_dir/last.pt`` (config, weights, optimiser, epoch) and resume from ``resume``."""
    if not samples:
        raise ValueError("no training samples")
    generator = seed_everything(seed)
    model = KeyframePolicy(config).to(device)
    steps_per_epoch = math.ceil(len(samples) / config.batch_size)
    optimizer, scheduler = make_optimizer(model, steps_per_epoch * epochs)
    start_epoch = 0
    if resume is not None:
        checkpoint = load_file(Path(resume))
        if KeyframeConfig.from_dict(checkpoint["config"]) != config:
            raise ValueError(f"{resume} was trained with config {checkpoint['config']['name']!r}"
                             f" with other values; resume needs the same config")
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        start_epoch = int(checkpoint["epoch"])
        if "rng" in checkpoint:
            generator.set_state(checkpoint["rng"])
    losses: list[float] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps_per_epoch * (epochs - start_epoch), desc="keyframe")
    checkpoint_path = None
    model.train()
    for epoch in range(start_epoch, epochs):
        order = torch.randperm(len(samples), generator=generator).tolist()
        for start in range(0, len(order), config.batch_size):
            batch = collate([samples[i] for i in order[start:start + config.batch_size]])
            loss = model.compute_loss(batch, augment=True, generator=generator)
            optimizer.zero_grad(set_to_none=True)
            loss["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            scheduler.step()
            losses.append(float(loss["total"].detach()))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.3f}", epoch=epoch + 1)
        if out_dir is not None:
            checkpoint_path = save_checkpoint(
                Path(out_dir) / "last.pt", model, optimizer, scheduler, epoch=epoch + 1,
                seed=seed, rng=generator.get_state())
        if log is not None:
            log(f"epoch {epoch + 1}/{epochs}: mean loss "
                f"{np.mean(losses[-steps_per_epoch:]):.4f}")
    if bar is not None:
        bar.close()
    metrics = evaluate(model, eval_samples) if eval_samples else {}
    if checkpoint_path is not None and metrics:
        checkpoint = load_file(checkpoint_path)
        checkpoint["metrics"] = metrics
        torch.save(checkpoint, checkpoint_path)
    return TrainResult(model, losses, checkpoint_path, metrics)
