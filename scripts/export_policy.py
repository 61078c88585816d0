"""Export a trained policy to a pretrained folder (config.json + model.safetensors) that
scripts/eval.py runs and that loads without running code.

    python scripts/export_policy.py --checkpoint runs/ldp/last.pt --out models/ldp
    python scripts/export_policy.py --checkpoint runs/hier_ldp.pt --out models/fmb_hierarchy
    python scripts/eval.py --policy models/fmb_hierarchy --obs-mode rgbd
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from fmb_tasks import cli
from policies.export import export_pretrained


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


def main(args: Args) -> None:
    manifest = None
    if args.manifest is not None:
        if not args.manifest.is_file():
            raise FileNotFoundError(f"manifest {args.manifest} does not exist")
        manifest = json.loads(args.manifest.read_text())
    out = export_pretrained(args.checkpoint, args.out, args.use_ema, manifest)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {out} ({size / 1e6:.2f} MB)")


if __name__ == "__main__":
    cli.run(main, Args)
