"""Pair a keyframe checkpoint with a low-level LDP/DP checkpoint into a hierarchical spec file
that scripts/eval.py (and ``make_policy``) runs like any other checkpoint.

    python -m scripts.make_hierarchical --keyframe runs/keyframe/last.pt \
        --low-level runs/ldp/last.pt --out runs/hier_ldp.pt
    python -m scripts.make_hierarchical --keyframe runs/keyframe/last.pt \
        --low-level runs/ldp/last.pt --no-ensemble --out runs/hier_ldp_no_ensemble.pt
    python -m scripts.eval --policy runs/hier_ldp.pt --obs-mode rgbd
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fmb_tasks import cli
from policies.hierarchical import read_hierarchical_spec, save_hierarchical_spec


@dataclass
class Args:
    keyframe: Path
    """The keyframe policy checkpoint (scripts/train_keyframe.py)."""
    low_level: Path
    """A pose-conditioned LDP or DP checkpoint (scripts/train_ldp.py / train_dp.py)."""
    out: Path
    """The spec file to write (.pt); it stores the two paths relative to its folder."""
    ensemble: bool = True
    """Temporal ensembling; --no-ensemble is the paper's "w/o Ensemble" ablation."""
    latency_s: float | None = None
    """Fix the inference latency the asynchronous executor assumes (s; reproducible runs
    whatever the machine's load). Default: the low level's setting (measured per inference)."""
    goal_rotation: str = "predicted"
    """Goal orientations: the keyframe policy's rotation head ("predicted") or "canonical"
    (a side grasp along the line from the robot base, then the hand's own orientation)."""


def main(args: Args) -> None:
    # Only a deviation from the low level's stored execution settings is written, so a spec
    # made without --no-ensemble follows whatever the checkpoint was trained with.
    overrides = {} if args.ensemble else {"ensemble": False}
    if args.latency_s is not None:
        overrides["latency_s"] = args.latency_s
    path = save_hierarchical_spec(args.out, args.keyframe, args.low_level, args.goal_rotation,
                                  **overrides)
    spec = read_hierarchical_spec(path)
    print(f"wrote {path}: keyframe {spec['keyframe']}, low level {spec['low_level']}, "
          f"goal rotation {spec['goal_rotation']}, execution overrides "
          f"{spec['execution'] or 'none'}")


if __name__ == "__main__":
    cli.run(main, Args)
