"""What a model needs from the env to be evaluated, stored in its pretrained folder.

An exported model's ``config.json`` carries an ``env`` block: the observation mode, the camera
size, the control mode and the liquid it was trained on. The evaluation tools read it, so
``scripts/eval.py --policy models/fmb_hierarchy`` needs no flags, and a flag that contradicts
the model is a one-line error naming both values before any env starts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from policies.training.checkpoint import CONFIG_FILE, is_pretrained_folder

#: The keys of a model's ``env`` block, named as ``EvalSettings``' fields.
ENV_KEYS = ("obs_mode", "camera_size", "control_mode", "liquid_scheme")
#: Keys renamed since models were exported: old name -> new name (read, never written).
RENAMED_ENV_KEYS = {"image_size": "camera_size"}
OBS_MODES = ("state", "rgbd", "pointcloud", "rgb", "depth")


def check_model_env(env: dict[str, Any]) -> dict[str, Any]:
    """``env`` if its keys and values are valid; a one-line ValueError otherwise."""
    unknown = sorted(set(env) - set(ENV_KEYS))
    if unknown:
        raise ValueError(f"unknown model env keys {unknown}; valid: {list(ENV_KEYS)}")
    if "obs_mode" in env and env["obs_mode"] not in OBS_MODES:
        raise ValueError(f"obs_mode {env['obs_mode']!r} is not one of {list(OBS_MODES)}")
    size = env.get("camera_size")
    if size is not None and (not isinstance(size, int) or size < 16):
        raise ValueError(f"camera_size must be an int >= 16 px or null, got {size!r}")
    return dict(env)


def env_from_demos(demos: Path) -> dict[str, Any]:
    """The observation settings and liquid of a demo set (its first episode's env kwargs)."""
    demos = Path(demos)
    if not demos.exists():
        raise FileNotFoundError(f"demo folder {demos} does not exist")
    files = sorted(demos.glob("*.json")) + sorted(demos.glob("episodes/*.json"))
    for path in files:
        info = json.loads(path.read_text()).get("env_info")
        if info is None:
            continue
        kwargs = info.get("env_kwargs", {})
        sensors = kwargs.get("sensor_configs") or {}
        env = {"obs_mode": kwargs.get("obs_mode", "state"),
               "camera_size": sensors.get("width"),
               "liquid_scheme": kwargs.get("liquid_scheme")}
        return {k: v for k, v in env.items() if v is not None}
    raise ValueError(f"no ManiSkill trajectory .json with env_info in {demos} or "
                     f"{demos}/episodes")


def model_env(policy: str) -> dict[str, Any]:
    """The ``env`` block of a pretrained folder; {} for a registered name or a training
    checkpoint, which do not record one."""
    path = Path(policy)
    if not is_pretrained_folder(path):
        return {}
    config = json.loads((path / CONFIG_FILE).read_text())
    env = config.get("env", {})
    return check_model_env({RENAMED_ENV_KEYS.get(k, k): v for k, v in env.items()})


def resolve_env(policy: str, *, allow_other_liquid: bool = False,
                **flags: Any) -> dict[str, Any]:
    """The env settings to evaluate ``policy`` with: each flag that is None takes the model's
    value; a flag that differs from the model's raises a one-line ValueError naming both.
    A model may be evaluated on another liquid than it was trained on only with
    ``allow_other_liquid`` (a transfer experiment, labelled as such by the caller)."""
    unknown = sorted(set(flags) - set(ENV_KEYS))
    if unknown:
        raise ValueError(f"unknown env settings {unknown}; valid: {list(ENV_KEYS)}")
    env = model_env(policy)
    resolved = {key: env.get(key) for key in ENV_KEYS}
    for key, value in flags.items():
        if value is None:
            continue
        if key in env and env[key] != value:
            if key == "liquid_scheme" and allow_other_liquid:
                resolved[key] = value
                continue
            hint = (" (pass --allow-other-liquid to evaluate it on another liquid on purpose)"
                    if key == "liquid_scheme" else "")
            raise ValueError(f"--{key.replace('_', '-')} {value!r} contradicts the model "
                             f"{policy}, which was trained with {key}={env[key]!r}{hint}")
        resolved[key] = value
    return resolved
