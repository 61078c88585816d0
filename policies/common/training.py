"""Training loops behind scripts/train_{vae,ldp,dp}.py: AdamW, cosine schedule with warmup,
EMA (policies), tqdm, TensorBoard when installed, checkpoints (``last.pt`` every
``save_every`` epochs and at the end) that hold everything needed to resume."""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, TensorDataset
from tqdm import tqdm

from policies.common.checkpoint import config_dict, read_checkpoint, save_checkpoint
from policies.common.dataset import ChunkDataset, action_chunks, load_episodes, split_episodes
from policies.common.diffusion import EMA


@dataclass
class RunConfig:
    out: Path = Path("runs/train")
    save_every: int = 10  # epochs
    resume: bool = False  # continue from out/last.pt
    max_steps: int | None = None  # stop after this many optimizer steps (smoke runs)
    eval_every: int = 0  # epochs; 0 = no periodic evaluation through fmb_tasks.evaluation
    eval_num_configs: int = 2
    eval_splits: tuple[str, ...] = ("in_domain",)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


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
        self.file.write(json.dumps({"step": step, **values}) + "\n")
        self.file.flush()
        if self.tb is not None:
            for key, value in values.items():
                self.tb.add_scalar(key, value, step)

    def close(self) -> None:
        self.file.close()
        if self.tb is not None:
            self.tb.close()


def _loop(model, loader: DataLoader, train_cfg, run: RunConfig, policy_type: str,
          config: dict[str, Any], ema: EMA | None, batch_fn, evaluate_fn=None) -> dict:
    out = Path(run.out)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=train_cfg.lr, weight_decay=train_cfg.weight_decay)
    total = train_cfg.epochs * len(loader)
    if run.max_steps is not None:
        total = min(total, run.max_steps)
    scheduler = cosine_with_warmup(optimizer, getattr(train_cfg, "warmup_steps", 0), total)
    epoch, step = 0, 0
    last = out / "last.pt"
    if run.resume and last.is_file():
        ckpt = read_checkpoint(last)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        if ema is not None and ckpt.get("ema"):
            ema.load_state_dict(ckpt["ema"])
        epoch, step = ckpt["epoch"], ckpt["step"]
        torch.set_rng_state(ckpt["rng"])
    logger = _Logger(out)
    history: list[float] = []

    def save() -> None:
        save_checkpoint(last, model, policy_type, config, optimizer=optimizer.state_dict(),
                        scheduler=scheduler.state_dict(), epoch=epoch, step=step,
                        ema=ema.state_dict() if ema is not None else None,
                        rng=torch.get_rng_state())

    bar = tqdm(total=total, initial=step, desc=f"train {policy_type}", unit="step")
    try:
        while epoch < train_cfg.epochs and step < total:
            model.train()
            for batch in loader:
                losses = model.compute_loss(batch_fn(batch))
                optimizer.zero_grad(set_to_none=True)
                losses["loss"].backward()
                optimizer.step()
                scheduler.step()
                if ema is not None:
                    ema.update(model)
                step += 1
                values = {f"train/{k}": float(v.detach()) for k, v in losses.items()}
                values["train/lr"] = scheduler.get_last_lr()[0]
                history.append(values["train/loss"])
                logger.log(step, values)
                bar.update()
                bar.set_postfix(loss=f"{values['train/loss']:.4f}", epoch=epoch)
                if step >= total:
                    break
            epoch += 1
            if epoch % run.save_every == 0 or epoch >= train_cfg.epochs or step >= total:
                save()
            if evaluate_fn is not None and run.eval_every and epoch % run.eval_every == 0:
                save()
                logger.log(step, evaluate_fn(last, epoch))
    finally:
        bar.close()
        logger.close()
    return {"checkpoint": str(last), "steps": step, "epochs": epoch, "losses": history}


def _tensor_batch(batch: list[torch.Tensor]) -> torch.Tensor:
    return batch[0]


def train_vae(cfg, data: list[Path], run: RunConfig) -> dict:
    """Fit the action autoencoder; report mean-latent reconstruction errors (mm, deg) on the
    held-out demos (or the training demos when there are none)."""
    from policies.common.action_repr import rigid_augment
    from policies.vae.modeling_vae import ActionVAE, reconstruction_errors

    tc = cfg.train
    seed_everything(tc.seed)
    episodes = load_episodes(data, action_offset=cfg.action_offset)
    train_eps, val_eps = split_episodes(episodes, tc.val_fraction, tc.seed)
    chunks = action_chunks(train_eps, cfg.horizon, cfg.action_frame)
    model = ActionVAE(cfg)
    resuming = run.resume and (Path(run.out) / "last.pt").is_file()
    augment_gen = torch.Generator().manual_seed(tc.seed + 1)
    yaw = math.radians(tc.augment_yaw_deg)
    augmenting = tc.augment_shift > 0 or yaw > 0

    def augment(batch: list[torch.Tensor]) -> torch.Tensor:
        if not augmenting:
            return batch[0]
        return rigid_augment(batch[0], tc.augment_shift, yaw, augment_gen)

    if not resuming:
        # With augmentation the normalizer spans the moved chunks too.
        model.action_norm.fit(torch.cat([chunks, augment([chunks])]) if augmenting else chunks)
    loader = DataLoader(TensorDataset(chunks), batch_size=tc.batch_size, shuffle=True,
                        generator=torch.Generator().manual_seed(tc.seed))
    result = _loop(model, loader, tc, run, "vae", config_dict(vae=cfg), None, augment)
    held_out = action_chunks(val_eps, cfg.horizon, cfg.action_frame) if val_eps else chunks
    result["reconstruction"] = reconstruction_errors(model, held_out)
    result["reconstruction_on"] = "held-out demos" if val_eps else "training demos"
    (Path(run.out) / "reconstruction.json").write_text(json.dumps(
        {k: result[k] for k in ("reconstruction", "reconstruction_on")}, indent=2))
    return result


def _periodic_eval(run: RunConfig):
    def evaluate_fn(checkpoint: Path, epoch: int) -> dict[str, float]:
        from fmb_tasks.evaluation import EvalSettings, evaluate
        from policies.registry import make_policy

        settings = EvalSettings(policy=str(checkpoint), splits=tuple(run.eval_splits),
                                num_configs=run.eval_num_configs, seeds=(0,), obs_mode="rgbd",
                                fluid=False)
        results = evaluate(settings, Path(run.out) / f"eval_epoch{epoch:04d}", make_policy,
                           videos_per_split=0)
        return {f"eval/{split}/success_rate": data["summary"]["success_rate"]["mean"]
                for split, data in results["aggregates"].items()}

    return evaluate_fn


def train_policy(model, cfg, data: list[Path], run: RunConfig,
                 extra_config: dict[str, Any]) -> dict:
    """Train an LDP or DP ``model`` (already holding its frozen VAE for an LDP)."""
    tc = cfg.train
    seed_everything(tc.seed)
    obs = cfg.obs
    episodes = load_episodes(data, action_offset=model.action_offset, cameras=obs.cameras,
                             image_size=obs.image_size, use_depth=obs.use_depth,
                             instructions=obs.goal_source == "instruction")
    train_eps, _ = split_episodes(episodes, tc.val_fraction, tc.seed)
    resuming = run.resume and (Path(run.out) / "last.pt").is_file()
    if not resuming:
        model.fit(train_eps)
    dataset = ChunkDataset(train_eps, model.horizon, obs.n_obs_steps, obs.proprio_history)
    loader = DataLoader(dataset, batch_size=tc.batch_size, shuffle=True, drop_last=False,
                        num_workers=tc.num_workers,
                        generator=torch.Generator().manual_seed(tc.seed))
    ema = EMA(model, power=tc.ema_power) if tc.ema else None
    config = {"policy": config_dict(policy=cfg)["policy"], **extra_config}
    evaluate_fn = _periodic_eval(run) if run.eval_every else None
    return _loop(model, loader, tc, run, model.policy_type, config, ema, lambda b: b,
                 evaluate_fn)
