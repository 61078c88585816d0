"""Evaluation trials per worker-hour: the full-length protocol beside the settled one, in one run.

Runs the same trials (one worker, this process, one math thread as each of two eval workers
gets) once as before: every trial ``max_steps`` long, the noise predictor run module by
module, ``--before-ddim-steps`` denoising steps; and once as now: each trial ended when its
outcome is settled (``fmb_tasks.evaluation.Settle``), the noise predictor frozen
(``ChunkDiffusionModel.freeze_for_inference``) and the model's own DDIM steps. The two
alternate per config so that both see the same machine load. With other DDIM steps the two
act differently, so outcomes may differ per config; with ``--before-ddim-steps 0`` (the
model's steps for both) they must agree. Prints per config: both outcomes, steps, wall
seconds, and the OE / TS that the settled trial carries to ``max_steps`` beside the full
trial's; then trials per worker-hour of each and their ratio, and whether every outcome
agrees. Ends with one JSON line.

    python benchmarks/bench_eval.py --configs 0 1 2 3
    python benchmarks/bench_eval.py --policy expert --configs 0 1
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace

import torch
import tyro

from fluid import DEFAULT_SCHEME
from fmb_tasks.evaluation import EvalSettings, _Job, run_trial
from fmb_tasks.jobs import limit_threads
from policies.model_env import resolve_env
from policies.registry import make_policy


@dataclass
class Args:
    policy: str = "models/fmb_hierarchy"
    """A registered policy or a model folder (its env settings are used, as in eval.py)."""
    split: str = "in_domain"
    configs: list[int] = field(default_factory=lambda: [0, 1, 2, 3])
    seed: int = 0
    settle_steps: int = 20
    """The settled protocol's hold (control steps of held success)."""
    max_steps: int = 300
    before_ddim_steps: int = 10
    """DDIM steps of the "before" protocol (the shipped model's until it ran 5); 0: the
    model's own."""


def make_unfrozen_policy(name: str, **options: object) -> object:
    """The policy as evaluated before: its noise predictor run as a module."""
    policy = make_policy(name, **options)
    low_level = getattr(policy, "low_level", policy)
    if hasattr(low_level, "model"):
        low_level.model._frozen_unets = None
    return policy


def trial(settings: EvalSettings, split: str, seed: int, index: int) -> tuple[dict, float]:
    factory = make_unfrozen_policy if settings.settle_steps == 0 else make_policy
    job = _Job(settings, split, seed, index, factory)
    start = time.perf_counter()
    outcome = run_trial(job)
    return outcome.__dict__, time.perf_counter() - start


def main(args: Args) -> None:
    limit_threads(1)
    torch.set_num_threads(1)
    env = resolve_env(args.policy)
    base = EvalSettings(policy=args.policy, splits=(args.split,), num_configs=50,
                        seeds=(args.seed,), obs_mode=env["obs_mode"] or "state",
                        image_size=env["image_size"], max_steps=args.max_steps,
                        liquid_scheme=env["liquid_scheme"] or DEFAULT_SCHEME, settle_steps=0)
    base.validate()
    before = ({"num_inference_steps": args.before_ddim_steps} if args.before_ddim_steps
              else {})
    protocols = {"full": replace(base, policy_options=before),
                 "settled": replace(base, settle_steps=args.settle_steps)}
    # Warm-up: env build, shader and Taichi compilation, cup assets; not timed.
    trial(protocols["settled"], args.split, args.seed, args.configs[0])
    rows, seconds = [], {name: 0.0 for name in protocols}
    for k, index in enumerate(args.configs):
        order = list(protocols) if k % 2 == 0 else list(reversed(protocols))
        row: dict = {"config": index}
        for name in order:
            outcome, wall = trial(protocols[name], args.split, args.seed, index)
            seconds[name] += wall
            row[name] = {"success": outcome["success"], "steps": outcome["steps"],
                         "wall_s": round(wall, 1), "spill": outcome["spill_fraction"],
                         "oe": outcome["orientation_error"],
                         "ts": outcome["trajectory_smoothness"],
                         "settled": outcome["settled"]}
        rows.append(row)
        f, s = row["full"], row["settled"]
        print(f"config {index:2d}: full {'ok ' if f['success'] else 'FAIL'} {f['steps']:3d} "
              f"steps {f['wall_s']:6.1f} s OE {f['oe']:.3f} TS {f['ts']:.2f} | settled "
              f"{'ok ' if s['success'] else 'FAIL'} {s['steps']:3d} steps {s['wall_s']:6.1f} s "
              f"OE {s['oe']:.3f} TS {s['ts']:.2f} ({s['settled']})", flush=True)
    n = len(args.configs)
    rate = {name: 3600.0 * n / seconds[name] for name in protocols}
    agree = sum(r["full"]["success"] == r["settled"]["success"] for r in rows)
    print(f"\n{args.policy} on {args.split}, {n} configs, seed {args.seed}, one worker:")
    print(f"  full    : {rate['full']:6.1f} trials per worker-hour")
    print(f"  settled : {rate['settled']:6.1f} trials per worker-hour "
          f"({rate['settled'] / rate['full']:.2f}x)")
    print(f"  outcomes agree on {agree} of {n} configs")
    print(json.dumps({"policy": args.policy, "split": args.split, "configs": args.configs,
                      "trials_per_worker_hour": rate,
                      "ratio": rate["settled"] / rate["full"], "outcomes_agree": agree,
                      "rows": rows}))


if __name__ == "__main__":
    main(tyro.cli(Args))
