"""Configuration pieces shared by the diffusion policies (LDP and DP), and dict round trips
for configs stored in checkpoints."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any


@dataclass
class DiffusionConfig:
    num_train_steps: int = 100  # DDPM steps
    num_inference_steps: int = 100  # DDIM steps at run time (<= num_train_steps)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    step_embed_dim: int = 256
    kernel_size: int = 5
    n_groups: int = 8


@dataclass
class ExecutionConfig:
    """How chunks are executed at run time (overridable when loading a checkpoint)."""

    ensemble: bool = True  # temporal ensembling (off = the "w/o Ensemble" ablation)
    ensemble_coefficient: float = 0.01  # m in w_i = exp(-m i), i = 0 the oldest prediction
    asynchronous: bool = True  # latency-aware asynchronous execution
    latency_s: float | None = None  # None: measured per inference; a number: reproducible
    replan_every: int = 1  # steps between inference starts (at least the latency)
    control_dt: float = 0.05  # s; the env's 20 Hz control
    # DDIM steps per inference; None: the model's diffusion config (num_inference_steps)
    num_inference_steps: int | None = None


def check_execution_overrides(overrides: dict[str, Any], also_valid: tuple[str, ...] = ()
                              ) -> None:
    """Raise naming the valid keys if ``overrides`` holds a key that is not an
    :class:`ExecutionConfig` field (or one of the caller's own ``also_valid`` options)."""
    valid = [f.name for f in dataclasses.fields(ExecutionConfig)]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ValueError(f"unknown execution overrides {unknown}; valid: "
                         f"{valid + list(also_valid)}")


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


def small_diffusion() -> DiffusionConfig:
    """The CPU presets' denoiser: a small U-Net, 10 DDIM steps at run time."""
    return DiffusionConfig(num_inference_steps=10, down_dims=(64, 128, 256), step_embed_dim=64)


def cpu_train() -> PolicyTrainConfig:
    return PolicyTrainConfig(epochs=30, warmup_steps=100, lr=3e-4)


def proprio_train() -> PolicyTrainConfig:
    return PolicyTrainConfig(epochs=100, batch_size=256, warmup_steps=200, lr=3e-4)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config dataclass from ``dataclasses.asdict`` output."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value, hint = data[f.name], hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = from_dict(hint, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)
