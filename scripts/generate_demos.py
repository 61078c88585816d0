"""Generate stability-screened FMB demonstrations as ManiSkill trajectory files, with the
training observations recorded (no separate replay pass).

    python scripts/generate_demos.py --num-episodes 400 --num-workers 2   # rgbd 64x64, train
    python scripts/generate_demos.py ... --obs-mode state                 # no images
    python scripts/generate_demos.py ... --no-filter      # the "w/o Traj. Filter" ablation set
    python scripts/generate_demos.py ... --carry-timing kinematic   # no surface-tilt bound
    python scripts/generate_demos.py ... --carry-timing kinematic --carry-path joint
                                          # and no orientation constraint: cuRobo-like plans
    python scripts/generate_demos.py ... --judge openai --judge-url http://127.0.0.1:8000/v1 \
        --judge-model Qwen/Qwen3-VL-8B-Instruct          # a local VLM server as grasp judge

The dataset goes to ``$FMB_DATA_DIR/demos/<split>-<obs mode>-<size>`` unless ``--out`` says
otherwise. Rerunning with the same settings resumes (finished episodes are skipped; a larger
``--num-episodes`` extends the set); other settings into the same folder are refused.
``python scripts/dataset_info.py DIR`` summarises a dataset.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from fmb_tasks import cli


@dataclass
class Args:
    out: Path | None = None
    """Dataset folder (outside git); default $FMB_DATA_DIR/demos/<split>-<obs mode>-<size>."""
    split: str = "train"
    num_episodes: int = 10
    num_workers: int = 1
    """Processes (the CPU simulator holds one env per process), or Ray actors."""
    backend: str = "local"
    """local (worker processes on this machine) or ray (one actor per worker on a cluster)."""
    ray_address: str | None = None
    """With --backend ray: HOST:PORT of the cluster's head, auto (the cluster this node is in),
    or none for a local Ray instance."""
    seed: int = 0
    """Episode i uses config i % num_configs(split) and seed seed + i."""
    obs_mode: str = "rgbd"
    """Observations recorded with each demo: state, state_dict, rgbd or pointcloud."""
    camera_size: int = 64
    """Camera resolution (square) for rgbd and pointcloud: 64, 128 or 256."""
    fluid_state_every: int = 10
    """Control steps between stored liquid states (1: every step)."""
    filter: bool = True
    """Tilt and fluid screens; --no-filter keeps every kinematically feasible plan."""
    carry_timing: str = "fluid-aware"
    """fluid-aware (the transport bounds the liquid's surface tilt and the hand's jerk),
    kinematic (arm limits only at half the acceleration, as a planner that knows nothing of
    the liquid) or panda-limits (the arm's full datasheet limits)."""
    carry_path: str = "cartesian"
    """cartesian (the hand's orientation fixed, the cup upright) or joint (a straight line in
    joint space between lift and descent: the cup tilts, as under a planner without an
    orientation constraint; needs a carry timing other than fluid-aware)."""
    judge: str = "geometric"
    """geometric (offline, deterministic) or openai (an OpenAI-compatible VLM server)."""
    judge_url: str | None = None
    judge_model: str | None = None
    judge_timeout: float = 30.0
    save_video: bool = False


def main(args: Args) -> None:
    # One software-rendering thread per worker: the workers already fill the cores.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from fmb_tasks.datagen.pipeline import GenerationSettings, default_out, generate

    settings = GenerationSettings(split=args.split, num_episodes=args.num_episodes,
                                  seed=args.seed, filter=args.filter,
                                  carry_timing=args.carry_timing, carry_path=args.carry_path,
                                  judge=args.judge,
                                  judge_url=args.judge_url, judge_model=args.judge_model,
                                  judge_timeout=args.judge_timeout, obs_mode=args.obs_mode,
                                  camera_size=args.camera_size,
                                  fluid_state_every=args.fluid_state_every,
                                  save_video=args.save_video)
    settings.validate()
    out = args.out if args.out is not None else default_out(settings)
    summary = generate(settings, out, num_workers=args.num_workers, backend=args.backend,
                       ray_address=args.ray_address)
    print(json.dumps({k: summary[k] for k in ("episodes", "accepted", "acceptance_rate",
                                              "episodes_ended_at", "stage_counts",
                                              "rejection_reasons", "demos_per_hour")}, indent=2))
    print(f"wrote {out}/trajectory.h5 (+.json), log.jsonl, summary.json and manifest.json")


if __name__ == "__main__":
    cli.run(main, Args)
