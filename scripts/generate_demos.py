"""Generate stability-screened FMB demonstrations as ManiSkill trajectory files.

    python scripts/generate_demos.py --out /data/fmb/demos --num-episodes 100 --num-workers 2
    python scripts/generate_demos.py ... --no-filter          # the "w/o Traj. Filter" ablation set
    python scripts/generate_demos.py ... --judge openai --judge-url http://127.0.0.1:8000/v1 \
        --judge-model Qwen/Qwen3-VL-8B-Instruct            # a local VLM server as grasp judge

Rerunning with the same settings resumes (finished episodes are skipped). Replay to get
observations:
    python -m fmb_tasks.replay --traj-path OUT/trajectory.h5 -o rgbd --use-env-states --save-traj
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import tyro

from fmb_tasks.datagen.pipeline import GenerationSettings, generate


@dataclass
class Args:
    out: Path
    """Output directory (outside git); episodes/, log.jsonl, trajectory.h5/.json, summary.json."""
    split: str = "train"
    num_episodes: int = 10
    num_workers: int = 1
    """Processes (the CPU simulator holds one env per process)."""
    seed: int = 0
    """Episode i uses config i % num_configs(split) and seed seed + i."""
    filter: bool = True
    """Tilt and fluid screens; --no-filter keeps every kinematically feasible plan."""
    judge: str = "geometric"
    """geometric (offline, deterministic) or openai (an OpenAI-compatible VLM server)."""
    judge_url: str | None = None
    judge_model: str | None = None
    judge_timeout: float = 30.0
    save_video: bool = False


def main(args: Args) -> None:
    settings = GenerationSettings(split=args.split, num_episodes=args.num_episodes,
                                  seed=args.seed, filter=args.filter, judge=args.judge,
                                  judge_url=args.judge_url, judge_model=args.judge_model,
                                  judge_timeout=args.judge_timeout, save_video=args.save_video)
    summary = generate(settings, args.out, num_workers=args.num_workers)
    print(json.dumps({k: summary[k] for k in ("episodes", "accepted", "acceptance_rate",
                                              "episodes_ended_at", "stage_counts",
                                              "rejection_reasons", "demos_per_hour")}, indent=2))
    print(f"wrote {args.out}/trajectory.h5 (+.json), log.jsonl and summary.json")


if __name__ == "__main__":
    main(tyro.cli(Args))
