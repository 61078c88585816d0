"""The training loop behind scripts/train_{vae,ldp,dp,keyframe}.py: AdamW, cosine schedule with
warm-up, EMA (policies), tqdm, TensorBoard when installed, checkpoints (``last.pt`` every
``save_every`` epochs and at the end) that hold everything needed to resume, and data
parallelism over ``torchrun`` processes (``policies.training.distributed``)."""

from __future__ import annotations

import json
import math
import random
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from policies.data.dataset import ChunkDataset, load_episodes, split_episodes
from policies.nn.diffusion import EMA
from policies.training.checkpoint import config_dict, load_file, save_checkpoint
from policies.training.distributed import (
    DistributedContext,
    ShardedBatchSampler,
    barrier,
    init_distributed,
    is_main_process,
    mean_across_processes,
    shard_generator,
    shutdown,
)


@dataclass
class RunConfig:
    out: Path = Path("runs/train")
    save_every: int = 10  # epochs
    resume: bool = False  # continue from out/last.pt
    max_steps: int | None = None  # stop after this many optimizer steps (smoke runs)
    eval_every: int = 0  # epochs; 0 = no periodic evaluation through fmb_tasks.evaluation
    eval_num_configs: int = 2
    eval_splits: tuple[str, ...] = ("in_domain",)
    grad_accumulation: int = 1  # micro-batches per optimizer step in each process
    device: str = "cpu"  # "cuda": one GPU per torchrun process (LOCAL_RANK)

    def resume_checkpoint(self) -> Path | None:
        """out/last.pt when resuming and it exists."""
        last = Path(self.out) / "last.pt"
        return last if self.resume and last.is_file() else None


@dataclass
class PolicyTrainConfig:
    epochs: int = 400
    batch_size: int = 64
    lr: float = 1e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 500
    ema: bool = True
    ema_power: float = 0.75
    val_fraction: float = 0.0
    seed: int = 0
    num_workers: int = 0


def cpu_train() -> PolicyTrainConfig:
    return PolicyTrainConfig(epochs=30, warmup_steps=100, lr=3e-4)


def proprio_train() -> PolicyTrainConfig:
    return PolicyTrainConfig(epochs=100, batch_size=256, warmup_steps=200, lr=3e-4)


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, numpy and torch; returns a torch generator seeded the same way."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def cosine_with_warmup(optimizer: torch.optim.Optimizer, warmup: int, total: int):
    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def _writer(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard not installed: log to metrics.jsonl only
        return None
    return SummaryWriter(str(out / "tb"))


class _Logger:
    def __init__(self, out: Path) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.tb = _writer(out)
        self.file = (out / "metrics.jsonl").open("a")

    def log(self, step: int, values: dict[str, float]) -> None:
        self.file.write(json.dumps({"step": step, "time": round(time.time(), 3), **values}) + "\n")
        self.file.flush()
        if self.tb is not None:
            for key, value in values.items():
                self.tb.add_scalar(key, value, step)

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


LossFn = Callable[[nn.Module, Any, torch.Generator], dict[str, torch.Tensor]]


def print_summary(result: dict, **extra: Any) -> None:
    """One JSON line (checkpoint, steps, final loss and ``extra``) per job: rank 0 prints it."""
    if is_main_process():
        losses = result["losses"]
        print(json.dumps({"checkpoint": result["checkpoint"], "steps": result["steps"],
                          "final_loss": losses[-1] if losses else None, **extra}))


def default_loss(model: nn.Module, batch: Any, generator: torch.Generator
                 ) -> dict[str, torch.Tensor]:
    return model.compute_loss(batch, generator=generator)


class _LossModule(nn.Module):
    """Puts ``loss_fn`` behind ``forward`` so DistributedDataParallel sees the step."""

    def __init__(self, model: nn.Module, loss_fn: LossFn) -> None:
        super().__init__()
        self.model, self.loss_fn = model, loss_fn

    def forward(self, batch: Any, generator: torch.Generator) -> dict[str, torch.Tensor]:
        return self.loss_fn(self.model, batch, generator)


@dataclass
class FitSettings:
    """What differs between the trainers that share :func:`fit`."""

    policy_type: str
    config: dict[str, Any]  # stored in the checkpoint; rebuilds the model
    epochs: int
    batch_size: int  # the global batch, over all processes and accumulation micro-batches
    lr: float
    weight_decay: float
    seed: int
    warmup_steps: int = 0
    grad_clip: float | None = None
    num_workers: int = 0
    loss_fn: LossFn = default_loss
    ema: EMA | None = None
    evaluate_fn: Callable[[Path, int], dict[str, float]] | None = None
    resume_from: Path | None = None  # a checkpoint of the same model to continue from
    unused_parameters: bool = False  # some parameters get no gradient in a step (DDP must know)
    progress: bool = True
    extra: dict[str, Any] = field(default_factory=dict)  # more checkpoint entries


def fit(model: nn.Module, dataset: Dataset, collate_fn: Callable | None, settings: FitSettings,
        run: RunConfig) -> dict:
    """The one training loop: AdamW, cosine schedule with warm-up, optional EMA and gradient
    clipping, data-parallel over ``torchrun`` processes (``policies.training.distributed``),
    checkpoints to ``run.out/last.pt`` that resume exactly.  Returns the checkpoint path, the
    steps and epochs done and the loss of every step (the global batch's mean)."""
    ctx = init_distributed(run.device)
    try:
        return _fit(model, dataset, collate_fn, settings, run, ctx)
    finally:
        shutdown(ctx)


def _fit(model: nn.Module, dataset: Dataset, collate_fn: Callable | None,
         settings: FitSettings, run: RunConfig, ctx: DistributedContext) -> dict:
    out = Path(run.out)
    device = ctx.device(run.device)
    model.to(device)
    sampler = ShardedBatchSampler(len(dataset), settings.batch_size, settings.seed,
                                  ctx.world_size, ctx.rank, run.grad_accumulation)
    loader = DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_fn,
                        num_workers=settings.num_workers)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=settings.lr, weight_decay=settings.weight_decay)
    total = settings.epochs * sampler.steps_per_epoch
    if run.max_steps is not None:
        total = min(total, run.max_steps)
    scheduler = cosine_with_warmup(optimizer, settings.warmup_steps, total)
    ema = settings.ema
    step = 0
    last = out / "last.pt"
    if settings.resume_from is not None:
        ckpt = load_file(settings.resume_from)
        kind = ckpt.get("policy_type") if isinstance(ckpt, dict) else None
        if kind != settings.policy_type or "optimizer" not in ckpt:
            raise ValueError(f"cannot resume a {settings.policy_type!r} run from "
                             f"{settings.resume_from}: it is not a {settings.policy_type!r} "
                             f"training checkpoint (policy type {kind!r})")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        if ema is not None and ckpt.get("ema"):
            ema.load_state_dict(ckpt["ema"])
        step = int(ckpt["step"])
    step_module: nn.Module = _LossModule(model, settings.loss_fn)
    if ctx.distributed:
        step_module = DistributedDataParallel(
            step_module, device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=settings.unused_parameters)
    logger = _Logger(out) if ctx.is_main else None
    history: list[float] = []
    per_epoch = sampler.steps_per_epoch

    def save() -> None:
        if ctx.is_main:
            save_checkpoint(last, model, settings.policy_type, settings.config,
                            optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                            epoch=step // per_epoch, step=step, seed=settings.seed,
                            ema=ema.state_dict() if ema is not None else None,
                            **settings.extra)
        barrier(ctx)

    bar = tqdm(total=total, initial=step, desc=f"train {settings.policy_type}", unit="step",
               disable=not (settings.progress and ctx.is_main))
    try:
        while step < total:
            model.train()
            epoch = step // per_epoch
            sampler.set_epoch(epoch, skip_steps=step - epoch * per_epoch)
            micro_batches = iter(loader)
            for _ in range(len(sampler) // run.grad_accumulation):
                losses = _optimizer_step(step_module, micro_batches, sampler, optimizer,
                                         params, settings, run, ctx, step, device)
                scheduler.step()
                if ema is not None:
                    ema.update(model)
                step += 1
                history.append(losses["train/loss"])
                if logger is not None:
                    logger.log(step, {**losses, "train/lr": scheduler.get_last_lr()[0]})
                bar.update()
                bar.set_postfix(loss=f"{losses['train/loss']:.4f}", epoch=epoch)
                if step >= total:
                    break
            epochs_done, epoch_done = divmod(step, per_epoch)[0], step % per_epoch == 0
            if (epoch_done and epochs_done % run.save_every == 0) or step >= total:
                save()
            if (settings.evaluate_fn is not None and run.eval_every and epoch_done
                    and epochs_done % run.eval_every == 0):
                save()
                if logger is not None:
                    logger.log(step, settings.evaluate_fn(last, epochs_done))
                barrier(ctx)
    finally:
        bar.close()
        if logger is not None:
            logger.close()
    return {"checkpoint": str(last), "steps": step, "epochs": step // per_epoch,
            "losses": history}


def _optimizer_step(step_module: nn.Module, micro_batches: Any, sampler: ShardedBatchSampler,
                    optimizer: torch.optim.Optimizer, params: list[nn.Parameter],
                    settings: FitSettings, run: RunConfig, ctx: DistributedContext,
                    step: int, device: torch.device) -> dict[str, float]:
    """One optimizer step over this process's micro-batches of the global batch; returns the
    global batch's mean of every loss term."""
    optimizer.zero_grad(set_to_none=True)
    sums: dict[str, torch.Tensor] = {}
    shards = sampler.shards_of_rank()
    for k, shard in enumerate(shards):
        batch = _to_device(next(micro_batches), device)
        generator = shard_generator(settings.seed, step, shard)
        last_micro = k == len(shards) - 1
        sync = nullcontext() if last_micro or not ctx.distributed else step_module.no_sync()
        with sync:
            losses = step_module(batch, generator)
            (losses["loss"] / len(shards)).backward()
        for key, value in losses.items():
            sums[key] = sums.get(key, 0.0) + value.detach().float() / len(shards)
    if settings.grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(params, settings.grad_clip)
    optimizer.step()
    keys = sorted(sums)
    means = mean_across_processes(torch.stack([sums[k] for k in keys]).cpu(), ctx)
    return {f"train/{k}": float(v) for k, v in zip(keys, means)}


def _to_device(batch: Any, device: torch.device) -> Any:
    if device.type == "cpu":
        return batch
    if isinstance(batch, torch.Tensor):
        return batch.to(device)
    if isinstance(batch, dict):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch


def train_policy(model, cfg, data: list[Path], run: RunConfig, extra_config: dict[str, Any],
                 evaluate_fn: Callable[[Path, int], dict[str, float]] | None = None) -> dict:
    """Train an LDP or DP ``model`` (already holding its frozen VAE for an LDP);
    ``evaluate_fn(checkpoint, epoch)`` runs every ``run.eval_every`` epochs
    (``policies.periodic_eval``)."""
    tc = cfg.train
    seed_everything(tc.seed)
    obs = cfg.obs
    episodes = load_episodes(data, action_offset=model.action_offset, cameras=obs.cameras,
                             input_size=obs.input_size, use_depth=obs.use_depth,
                             instructions=obs.goal_source == "instruction")
    train_eps, _ = split_episodes(episodes, tc.val_fraction, tc.seed)
    resume_from = run.resume_checkpoint()
    if resume_from is None:
        model.fit(train_eps)
    dataset = ChunkDataset(train_eps, model.horizon, obs.n_obs_steps, obs.proprio_history)
    settings = FitSettings(
        model.policy_type, {"policy": config_dict(policy=cfg)["policy"], **extra_config},
        tc.epochs, tc.batch_size, tc.lr, tc.weight_decay, tc.seed,
        warmup_steps=tc.warmup_steps, num_workers=tc.num_workers,
        ema=EMA(model, power=tc.ema_power) if tc.ema else None,
        evaluate_fn=evaluate_fn if run.eval_every else None, resume_from=resume_from)
    return fit(model, dataset, None, settings, run)
