"""Checkpoints in two layouts.

- **Training checkpoints** (``last.pt``): one file per model with ``policy_type``, its config
  (and the VAE's for an LDP), the weights (EMA weights as ``ema`` when trained with EMA; those
  are used for inference), the normalizers (buffers of the model) and the optimizer state for
  resuming. They hold tensors and plain containers only and are read with
  ``torch.load(weights_only=True)`` (``load_file``).
- **Pretrained folders** (LeRobot's layout, for sharing and evaluating): ``config.json``
  (``policy_type``, the config) and ``model.safetensors`` (the inference weights, EMA ones when
  trained with EMA). ``scripts/export_policy.py`` writes them from a training checkpoint.

Neither can run code on the machine that loads it, and a truncated or corrupt file is one
clear error naming it."""

from __future__ import annotations

import dataclasses
import json
import pickle
import typing
import zipfile
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import nn

from policies.training.model_types import MODEL_TYPES, model_builder

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
PRETRAINED_FORMAT = 1


def is_pretrained_folder(path: Path) -> bool:
    return Path(path).is_dir()


def save_pretrained(folder: Path, policy_type: str, config: dict[str, Any],
                    weights: dict[str, torch.Tensor] | None = None, **meta: Any) -> Path:
    """Write ``folder/config.json`` (and ``folder/model.safetensors`` when ``weights`` are
    given; a hierarchical folder holds only the config that names its two parts)."""
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if weights is not None:
        # safetensors refuses tensors that share memory: store each as its own copy.
        tensors = {k: v.detach().cpu().contiguous().clone() for k, v in weights.items()}
        tmp = folder / (WEIGHTS_FILE + ".tmp")
        save_file(tensors, str(tmp), metadata={"policy_type": policy_type})
        tmp.replace(folder / WEIGHTS_FILE)
    text = json.dumps({"policy_type": policy_type, "format": PRETRAINED_FORMAT,
                       "config": config, **meta}, indent=2)
    tmp = folder / (CONFIG_FILE + ".tmp")
    tmp.write_text(text + "\n")
    tmp.replace(folder / CONFIG_FILE)
    return folder


def _reason(error: BaseException) -> str:
    """The first line of an error's message (its type where it has none), short enough for
    the one line that reports it."""
    text = str(error)
    return (text.splitlines()[0] if text else type(error).__name__)[:160]


def _read_exported(path: Path, read: Callable[[Path], Any],
                   unreadable: tuple[type[Exception], ...], missing: str) -> Any:
    """``read(path)`` of a file of a pretrained folder, or one error that says how to write it
    again: FileNotFoundError ``missing`` where there is none, ValueError naming it where
    ``read`` fails with one of ``unreadable``."""
    if not path.is_file():
        raise FileNotFoundError(missing)
    try:
        return read(path)
    except unreadable as error:
        raise ValueError(f"{path} is corrupt or truncated ({_reason(error)}); export the "
                         f"model again") from None


def read_pretrained_config(folder: Path) -> dict[str, Any]:
    folder = Path(folder)
    path = folder / CONFIG_FILE
    config = _read_exported(
        path, lambda p: json.loads(p.read_text()), (json.JSONDecodeError, UnicodeDecodeError),
        f"{folder} is not a pretrained model folder: no {CONFIG_FILE} (write one with python "
        f"scripts/export_policy.py)")
    if not isinstance(config, dict) or "policy_type" not in config:
        raise ValueError(f"{path} has no 'policy_type'; export the model again")
    return config


def read_pretrained(folder: Path) -> dict[str, Any]:
    """A pretrained folder as the dict a training checkpoint reads as (``policy_type``,
    ``config``, ``model`` weights), so the same builders take either."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file as load_safetensors

    folder = Path(folder)
    config = read_pretrained_config(folder)
    tensors = _read_exported(
        folder / WEIGHTS_FILE, lambda p: load_safetensors(str(p)), (SafetensorError, OSError),
        f"{folder} has no {WEIGHTS_FILE} (export the model again with python "
        f"scripts/export_policy.py)")
    return {**config, "model": tensors}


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
        raise ValueError(f"checkpoint {path} holds objects other than tensors and plain "
                         f"containers, which could run code when loaded; refusing it "
                         f"({_reason(error)})") from None
    # A few stray bytes reach torch's legacy unpickler, which fails with an IndexError.
    except (RuntimeError, EOFError, IndexError, zipfile.BadZipFile, OSError) as error:
        raise ValueError(f"checkpoint {path} is corrupt or truncated ({_reason(error)}); "
                         f"retrain or copy it again") from None


def checkpoint_type(path: Path) -> str | None:
    """The ``policy_type`` a file declares (None if it declares none), read cheaply: the
    tensors are memory-mapped, not loaded, so callers can dispatch before the real load; a
    pretrained folder's is read from its config.json."""
    if is_pretrained_folder(path):
        return read_pretrained_config(path).get("policy_type")
    ckpt = load_file(Path(path), mmap=True)
    return ckpt.get("policy_type") if isinstance(ckpt, dict) else None


def checkpoint_config(path: Path) -> dict[str, Any]:
    """The stored config of a checkpoint file or pretrained folder (tensors not loaded)."""
    if is_pretrained_folder(path):
        return read_pretrained_config(path).get("config", {})
    return load_file(Path(path), mmap=True).get("config", {})


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A training checkpoint file or a pretrained folder of a registered model type (an LDP,
    DP or VAE)."""
    path = Path(path)
    ckpt = read_pretrained(path) if is_pretrained_folder(path) else load_file(path)
    if not isinstance(ckpt, dict) or ckpt.get("policy_type") not in MODEL_TYPES:
        kind = ckpt.get("policy_type") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"checkpoint {path} holds policy type {kind!r}; valid: "
                         f"{sorted(MODEL_TYPES)}")
    missing = [k for k in ("config", "model") if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint {path} is incomplete: no {missing}")
    return ckpt


def build_model(ckpt: dict[str, Any], use_ema: bool = True) -> nn.Module:
    """The model a checkpoint describes, with its (EMA) weights loaded, in eval mode."""
    model = model_builder(ckpt["policy_type"])(ckpt["config"])
    model.load_state_dict(inference_weights(ckpt, use_ema))
    return model.eval()


def inference_weights(ckpt: dict[str, Any], use_ema: bool = True) -> dict[str, torch.Tensor]:
    return ckpt["ema"]["model"] if use_ema and ckpt.get("ema") else ckpt["model"]


def config_dict(**configs: Any) -> dict[str, Any]:
    return {k: asdict(v) for k, v in configs.items()}


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config dataclass from ``dataclasses.asdict`` output. A class's
    ``RENAMED_FIELDS`` (old name -> new name) lets configs saved before a rename load: keys
    that are not fields are skipped, so an old name would otherwise fall back silently to the
    default."""
    hints = typing.get_type_hints(cls)
    data = {getattr(cls, "RENAMED_FIELDS", {}).get(k, k): v for k, v in data.items()}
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
