"""Procedural assets: revolved cups (``cups``) and table/background textures (``textures``).

Only the cup API is re-exported here; ``cups`` needs just numpy and trimesh.
"""

from fmb_tasks.assets.cups import (
    CUP_DISTRIBUTIONS,
    CUP_FAMILIES,
    CUP_PARAM_RANGES,
    MAX_OUTER_RADIUS,
    CupAsset,
    CupParams,
    build_cup_asset,
    sample_cup_params,
)

__all__ = [
    "CUP_DISTRIBUTIONS",
    "CUP_FAMILIES",
    "CUP_PARAM_RANGES",
    "MAX_OUTER_RADIUS",
    "CupAsset",
    "CupParams",
    "build_cup_asset",
    "sample_cup_params",
]
