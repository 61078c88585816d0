"""FMB's main job: the shipped system (RVT-style keyframe policy + Latent Diffusion Policy,
``models/fmb_hierarchy``) beside the planner expert on the first configs of every evaluation
split, liquid on. It prints a Table I-style table and writes per-trial logs, videos and the
snapshot strips of failed trials under ``--out``.

    python scripts/main_job.py                                  # 2 configs x 4 splits
    python scripts/main_job.py --splits in_domain --configs-per-split 1 --no-expert
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fluid import DEFAULT_SCHEME
from fmb_tasks import cli
from fmb_tasks.evaluation import EvalSettings, evaluate
from fmb_tasks.report import merge_tables
from fmb_tasks.splits import EVAL_SPLITS, check_split
from policies.model_env import resolve_env
from policies.registry import make_policy
from policies.training.checkpoint import checkpoint_type

REBUILD = "bash scripts/build_model.sh (data, training and export; see docs/model.md)"


@dataclass
class Args:
    out: Path = Path("outputs/main")
    """Directory for the evaluation runs (logs, videos, frames) and summary.md."""
    model: Path = Path("models/fmb_hierarchy")
    """The shipped hierarchical policy (a pretrained folder)."""
    splits: list[str] = field(default_factory=lambda: list(EVAL_SPLITS))
    """Evaluation splits: any of in_domain ood_object ood_scene ood_object_scene."""
    configs_per_split: int = 2
    """The first N fixed configs of each split (a smoke run: the benchmark uses 50)."""
    seed: int = 0
    num_workers: int = 2
    """Processes (the CPU simulator holds one env per process)."""
    videos_per_split: int = 1
    expert: bool = True
    """Also run the planner expert (privileged: it reads the scene) on the same configs."""


def check_model(path: Path) -> None:
    """Load the shipped model once here, so a missing or corrupt file is one clear line before
    any worker starts."""
    try:
        kind = checkpoint_type(path)
        if kind != "hierarchical":
            raise ValueError(f"it holds policy type {kind!r}, not 'hierarchical'")
        make_policy(str(path))
    except (FileNotFoundError, ValueError) as error:
        raise ValueError(f"the shipped model {path} is missing or corrupt ({error}); rebuild "
                         f"it with {REBUILD}") from None


def main(args: Args) -> None:
    splits = tuple(args.splits)
    for split in splits:
        check_split(split)
    check_model(args.model)
    # The model's observation settings and liquid come from its config.json; the expert
    # reads the scene, on the same liquid.
    model_env = resolve_env(str(args.model))
    liquid = model_env["liquid_scheme"] or DEFAULT_SCHEME
    runs = [(str(args.model), model_env["obs_mode"] or "state", model_env["camera_size"])]
    if args.expert:
        runs.append(("expert", "state", None))
    results = []
    for policy, obs_mode, camera_size in runs:
        settings = EvalSettings(policy=policy, splits=splits, num_configs=args.configs_per_split,
                                seeds=(args.seed,), obs_mode=obs_mode, fluid=True,
                                liquid_scheme=liquid, camera_size=camera_size)
        out = args.out / Path(policy).name
        evaluate(settings, out, make_policy, num_workers=args.num_workers,
                 videos_per_split=args.videos_per_split)
        results.append(out / "results.json")
    table = merge_tables(results)
    header = (f"Smoke run: configs 0-{args.configs_per_split - 1} of each split, seed "
              f"{args.seed}, liquid on (the benchmark's rows use 50 configs per split). "
              f"{args.model} sees only the cameras, the instruction and its own joints; the "
              f"expert is privileged (it reads the cup's pose).")
    (args.out / "summary.md").write_text(f"{header}\n\n{table}\n")
    print(f"{header}\n\n{table}\n\nwrote {args.out}/summary.md, the runs' episodes.jsonl, "
          f"videos and failure frames")


if __name__ == "__main__":
    cli.run(main, Args)
