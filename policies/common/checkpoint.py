"""Checkpoints: one file per model with ``policy_type``, its config (and the VAE's for an LDP),
the weights (EMA weights as ``ema`` when trained with EMA; those are used for inference),
the normalizers (buffers of the model) and the optimizer state for resuming.

Files hold tensors and plain containers only and are read with ``torch.load(weights_only=
True)`` (``load_file``): a checkpoint that someone shares cannot run code on the machine that
loads it, and a truncated or corrupt file is one clear error naming it."""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import nn

POLICY_TYPES = ("vae", "ldp", "dp")


def save_checkpoint(path: Path, model: nn.Module, policy_type: str, config: dict[str, Any],
                    **extra: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"policy_type": policy_type, "config": config, "model": model.state_dict(), **extra}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)  # never leave a torn checkpoint behind


def load_file(path: Path, mmap: bool = False) -> Any:
    """``torch.load`` that unpickles tensors and plain containers only (never code)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        return torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except pickle.UnpicklingError as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"checkpoint {path} holds objects other than tensors and plain "
                         f"containers, which could run code when loaded; refusing it "
                         f"({reason[:160]})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ValueError(f"checkpoint {path} is corrupt or truncated ({reason[:160]}); "
                         f"retrain or copy it again") from None


def checkpoint_type(path: Path) -> str | None:
    """The ``policy_type`` a file declares (None if it declares none), read cheaply: the
    tensors are memory-mapped, not loaded, so callers can dispatch before the real load."""
    ckpt = load_file(Path(path), mmap=True)
    return ckpt.get("policy_type") if isinstance(ckpt, dict) else None


def read_checkpoint(path: Path) -> dict[str, Any]:
    path = Path(path)
    ckpt = load_file(path)
    if not isinstance(ckpt, dict) or ckpt.get("policy_type") not in POLICY_TYPES:
        kind = ckpt.get("policy_type") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"checkpoint {path} holds policy type {kind!r}; valid: "
                         f"{list(POLICY_TYPES)}")
    missing = [k for k in ("config", "model") if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint {path} is incomplete: no {missing}")
    return ckpt


def build_model(ckpt: dict[str, Any], use_ema: bool = True) -> nn.Module:
    """The model a checkpoint describes, with its (EMA) weights loaded, in eval mode."""
    from policies.common.config import from_dict

    kind, config = ckpt["policy_type"], ckpt["config"]
    if kind == "vae":
        from policies.vae.configuration_vae import VAEConfig
        from policies.vae.modeling_vae import ActionVAE

        model: nn.Module = ActionVAE(from_dict(VAEConfig, config["vae"]))
    elif kind == "ldp":
        from policies.ldp.configuration_ldp import LDPConfig
        from policies.ldp.modeling_ldp import LatentDiffusionPolicy
        from policies.vae.configuration_vae import VAEConfig

        model = LatentDiffusionPolicy(from_dict(LDPConfig, config["policy"]),
                                      from_dict(VAEConfig, config["vae"]))
    else:
        from policies.dp.configuration_dp import DPConfig
        from policies.dp.modeling_dp import DiffusionPolicy

        model = DiffusionPolicy(from_dict(DPConfig, config["policy"]))
    weights = ckpt["ema"]["model"] if use_ema and ckpt.get("ema") else ckpt["model"]
    model.load_state_dict(weights)
    return model.eval()


def config_dict(**configs: Any) -> dict[str, Any]:
    return {k: asdict(v) for k, v in configs.items()}
