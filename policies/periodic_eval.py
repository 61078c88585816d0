"""Evaluation in the env during training (``--run.eval-every``): above both the trainers and
the evaluation protocol, so neither imports the other."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from fmb_tasks.evaluation import EvalSettings, evaluate
from policies.registry import make_policy
from policies.training.training import RunConfig


def periodic_evaluation(run: RunConfig) -> Callable[[Path, int], dict[str, float]]:
    """``evaluate_fn(checkpoint, epoch)``: success rate per split of ``run.eval_splits`` on
    ``run.eval_num_configs`` configs (seed 0, rgbd, no liquid: a quick training signal, not
    the benchmark's protocol)."""

    def evaluate_fn(checkpoint: Path, epoch: int) -> dict[str, float]:
        settings = EvalSettings(policy=str(checkpoint), splits=tuple(run.eval_splits),
                                num_configs=run.eval_num_configs, seeds=(0,), obs_mode="rgbd",
                                fluid=False)
        results = evaluate(settings, Path(run.out) / f"eval_epoch{epoch:04d}", make_policy,
                           videos_per_split=0)
        return {f"eval/{split}/success_rate": data["summary"]["success_rate"]["mean"]
                for split, data in results["aggregates"].items()}

    return evaluate_fn
