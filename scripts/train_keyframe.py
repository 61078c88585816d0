"""Train the keyframe (RVT-2-style) policy on annotated FMB demos and report its keyframe
errors on held-out demos per split.

    python -m scripts.train_keyframe --data demos/train --eval-data demos/eval --config paper \
        --epochs 100 --out runs/keyframe
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from fmb_tasks import cli
from policies.keyframe.configuration_keyframe import get_config
from policies.keyframe.dataset import load_samples
from policies.keyframe.training import format_metrics, split_by_episode, train
from policies.training.distributed import is_main_process


@dataclass
class Args:
    data: Path
    """Demo .h5 file or directory of annotated demos to train on."""
    out: Path = Path("runs/keyframe")
    """Output directory: last.pt (config, weights, optimiser) and metrics.json."""
    config: str = "paper"
    """Preset: paper or cpu."""
    epochs: int | None = None
    """Epochs (default: the config's)."""
    rotation_head: str | None = None
    """rot6d (a regressed 6D rotation) or bins (RVT-2's per-axis euler bins, which keep
    several modes); default: the preset's."""
    seed: int = 0
    resume: Path | None = None
    """Checkpoint to continue from (same config)."""
    eval_data: Path | None = None
    """Held-out demos (any splits); metrics are reported per split. Without it, val_fraction
    of the training episodes are held out."""
    val_fraction: float = 0.1
    device: str = "cpu"
    """cpu, or cuda (under torchrun: one GPU per process)."""
    grad_accumulation: int = 1
    """Micro-batches per optimizer step in each process (the batch size stays global)."""


def main(args: Args) -> None:
    config = get_config(args.config)
    if args.rotation_head is not None:
        config = config.replace(rotation_head=args.rotation_head)
    samples = load_samples(args.data, config)
    if args.eval_data is not None:
        train_samples, eval_samples = samples, load_samples(args.eval_data, config)
    else:
        train_samples, eval_samples = split_by_episode(samples, args.val_fraction, args.seed)
    print(f"{len(train_samples)} training samples, {len(eval_samples)} held-out samples")
    result = train(config, train_samples, epochs=args.epochs or config.epochs, seed=args.seed,
                   out_dir=args.out, resume=args.resume, eval_samples=eval_samples,
                   device=args.device, progress=True, log=print,
                   grad_accumulation=args.grad_accumulation)
    if result.metrics and is_main_process():
        print(format_metrics(result.metrics))
        args.out.mkdir(parents=True, exist_ok=True)  # a resumed, finished run trained nothing
        (args.out / "metrics.json").write_text(json.dumps(result.metrics, indent=2))
    print(f"checkpoint: {result.checkpoint}")


if __name__ == "__main__":
    cli.run(main, Args)
