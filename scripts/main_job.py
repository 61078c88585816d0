"""FMB's main job on its small default: build the assets and run the scripted reference once in
each evaluation split, writing trajectories, mp4 videos and per-episode metrics.

    python scripts/main_job.py --out outputs/main --splits in_domain ood_object
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from fmb_tasks import cli
from fmb_tasks.rollout import markdown_table, record_episode
from fmb_tasks.splits import EVAL_SPLITS, check_split
from policies.scripted import ScriptedPolicy


@dataclass
class Args:
    out: Path = Path("outputs/main")
    """Directory for trajectories (.h5/.json), videos (.mp4) and metrics (.json, .md)."""
    splits: list[str] = field(default_factory=lambda: list(EVAL_SPLITS))
    """Splits to run: any of in_domain ood_object ood_scene ood_object_scene train."""
    config_index: int = 0
    """Which of each split's fixed configurations to run."""
    seed: int = 0
    """Reset seed (robot joint noise)."""
    obs_mode: str = "rgbd"
    """Observation mode recorded in the trajectory: state, state_dict, rgbd or pointcloud."""
    video: bool = True
    """Write an mp4 per episode from the human render camera."""


def main(args: Args) -> None:
    for split in args.splits:
        check_split(split)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for split in tqdm(args.splits, desc="scripted episodes", unit="split"):
        results.append(record_episode(ScriptedPolicy(), split, args.config_index, args.seed,
                                      out_dir=args.out / split, obs_mode=args.obs_mode,
                                      video=args.video))
    table = markdown_table(results)
    (args.out / "summary.md").write_text(table + "\n")
    (args.out / "summary.json").write_text(json.dumps([r.to_json() for r in results], indent=2))
    print(table)
    print(f"\nwrote {args.out}/summary.md, per-split trajectories, videos and metrics")


if __name__ == "__main__":
    cli.run(main, Args)
