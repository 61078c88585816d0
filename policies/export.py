"""Export a training checkpoint (or a hierarchical spec) to a pretrained folder:
``config.json`` + ``model.safetensors``, LeRobot's layout, which loads without unpickling.
A hierarchical system becomes one folder with its two parts as sub-folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from policies.model_env import check_model_env
from policies.training.checkpoint import (
    CONFIG_FILE,
    PRETRAINED_FORMAT,
    checkpoint_type,
    inference_weights,
    load_file,
    read_checkpoint,
    save_pretrained,
)

EXPORTABLE_TYPES = ("ldp", "dp", "vae", "keyframe", "hierarchical")


def export_pretrained(checkpoint: Path, out: Path, use_ema: bool = True,
                      manifest: dict[str, Any] | None = None,
                      env: dict[str, Any] | None = None) -> Path:
    """Write the pretrained folder ``out`` for ``checkpoint``; ``manifest`` (data, commit,
    commands, measured results) is stored in its config.json, and so is ``env``, what the
    model needs to be evaluated (``policies.model_env``: observation mode, camera size,
    control mode, the liquid it was trained on). Returns ``out``."""
    checkpoint, out = Path(checkpoint), Path(out)
    if not checkpoint.exists():
        raise FileNotFoundError(f"checkpoint {checkpoint} does not exist")
    if out.resolve() == checkpoint.resolve():
        raise ValueError(f"--out {out} is the checkpoint itself; give a new folder")
    kind = checkpoint_type(checkpoint)
    if kind not in EXPORTABLE_TYPES:
        raise ValueError(f"{checkpoint} holds policy type {kind!r}; exportable types: "
                         f"{', '.join(EXPORTABLE_TYPES)}")
    meta: dict[str, Any] = {"env": check_model_env(env)} if env else {}
    if manifest:
        meta["manifest"] = manifest
    if kind == "hierarchical":
        from policies.hierarchical import read_hierarchical_spec

        spec = read_hierarchical_spec(checkpoint)
        if out.exists():
            shutil.rmtree(out)  # a stale part must not survive next to new ones
        export_pretrained(spec["keyframe"], out / "keyframe", use_ema)
        export_pretrained(spec["low_level"], out / "low_level", use_ema)
        config = {"policy_type": kind, "format": PRETRAINED_FORMAT, "keyframe": "keyframe",
                  "low_level": "low_level", "execution": spec["execution"],
                  "goal_rotation": spec["goal_rotation"], **meta}
        (out / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
        return out
    if kind == "keyframe":
        ckpt = load_file(checkpoint)
        weights = ckpt["model"]
    else:
        ckpt = read_checkpoint(checkpoint)
        weights = inference_weights(ckpt, use_ema)
    return save_pretrained(out, kind, ckpt["config"], weights, **meta)
