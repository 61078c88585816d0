"""Diffusion Policy baseline: the same conditioning and U-Net, diffusing raw 32x10 chunks."""

from typing import Any

from policies.training.checkpoint import from_dict
from policies.training.model_types import register_model_type


def _build(config: dict[str, Any]):
    from policies.dp.configuration_dp import DPConfig
    from policies.dp.modeling_dp import DiffusionPolicy

    return DiffusionPolicy(from_dict(DPConfig, config["policy"]))


register_model_type("dp", _build)
