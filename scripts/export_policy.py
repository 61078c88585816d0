"""Export a trained policy to a pretrained folder (config.json + model.safetensors) that
scripts/eval.py runs and that loads without running code.

    python scripts/export_policy.py --checkpoint runs/ldp/last.pt --out models/ldp
    python scripts/export_policy.py --checkpoint runs/hier_ldp.pt --out models/fmb_hierarchy
    python scripts/export_policy.py --checkpoint runs/hier_ldp.pt --out models/mine \
        --demos ~/.cache/fmb/data/demos/train-rgbd-64
    python scripts/eval.py --policy models/mine      # obs mode, camera size, liquid: the model's

The model's ``env`` block (observation mode, camera size, control mode, liquid) comes from the
demos it was trained on (``--demos``) or from the flags; a flag overrides the demos.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from fmb_tasks import cli
from policies.export import export_pretrained
from policies.model_env import check_model_env, env_from_demos


@dataclass
class Args:
    checkpoint: Path
    """A training checkpoint (LDP, DP, VAE, keyframe .pt) or a hierarchical spec file."""
    out: Path
    """The folder to write."""
    use_ema: bool = True
    """Export the EMA weights of a policy trained with EMA (what evaluation uses)."""
    manifest: Path | None = None
    """A JSON file (data, commit, commands, measured results) stored in config.json."""
    demos: Path | None = None
    """The demo folder the model was trained on: its observation mode, camera size and liquid
    go into the model's config, so that evaluation needs no flags."""
    obs_mode: str | None = None
    """Observation mode the model reads (overrides the demos')."""
    camera_size: int | None = None
    """Camera resolution (px, square) the model was trained at (overrides the demos')."""
    liquid_scheme: str | None = None
    """The liquid the model was trained on (overrides the demos')."""


def control_mode(checkpoint: Path) -> str | None:
    """The control mode the policy in ``checkpoint`` acts in (its class's); None for a part
    that does not act on its own (a VAE, a keyframe policy)."""
    from policies.registry import RUNNABLE_TYPES, make_policy
    from policies.training.checkpoint import checkpoint_type

    if checkpoint_type(checkpoint) not in RUNNABLE_TYPES:
        return None
    return make_policy(str(checkpoint)).control_mode


def main(args: Args) -> None:
    manifest = None
    if args.manifest is not None:
        if not args.manifest.is_file():
            raise FileNotFoundError(f"manifest {args.manifest} does not exist")
        manifest = json.loads(args.manifest.read_text())
    env = env_from_demos(args.demos) if args.demos is not None else {}
    flags = {"obs_mode": args.obs_mode, "camera_size": args.camera_size,
             "liquid_scheme": args.liquid_scheme}
    env.update({k: v for k, v in flags.items() if v is not None})
    if env:
        mode = control_mode(args.checkpoint)
        env = check_model_env({**env, **({"control_mode": mode} if mode else {})})
    out = export_pretrained(args.checkpoint, args.out, args.use_ema, manifest, env or None)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {out} ({size / 1e6:.2f} MB)")


if __name__ == "__main__":
    cli.run(main, Args)
