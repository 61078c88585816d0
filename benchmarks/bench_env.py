"""Throughput of FMB-CupTransport-v1 on this machine, measured side by side in one run.

Prints control steps/s for each observation mode with the liquid off and on (random
pd_joint_delta_pos actions, one CPU env, no scene rebuild inside the timed loop), each one's
ratio to state-without-liquid, the same for the camera modes with mani-skill's original Panda
meshes (``robot_visuals="original"``) beside the default render-light ones, the time of a
reset (which rebuilds the scene, robot included), and the asset build time per cup family
(cold cache vs. warm cache). Ends with one JSON line.

Random actions mostly leave the cup where it stands, so its liquid sleeps
(``fluid_sleep_after``). ``--carry`` also times the planner expert's episode (in_domain
config 0) per liquid scheme, and reports the rate over the control steps in which the liquid
was integrated: what a policy pays while it carries the cup.

    python benchmarks/bench_env.py --steps 200
    python benchmarks/bench_env.py --obs-modes rgbd --liquid-schemes pbf wcsph --carry
"""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro

import fluid
import fmb_tasks  # noqa: F401
from fmb_tasks.assets.cups import CUP_FAMILIES, build_cup_asset, sample_cup_params
from fmb_tasks.env_ids import MAX_EPISODE_STEPS


@dataclass
class Args:
    steps: int = 200
    """Timed control steps per observation mode (after 10 warm-up steps)."""
    obs_modes: list[str] = field(default_factory=lambda: ["state", "rgbd"])
    cups_per_family: int = 3
    compare_original_visuals: bool = True
    """Also time the camera modes with the original robot meshes."""
    liquid_schemes: list[str] = field(default_factory=lambda: [fluid.DEFAULT_SCHEME])
    """Liquid solvers to time (fluid.SCHEMES), each beside the others in the same run."""
    carry: bool = False
    """Also time the expert's episode, over the steps in which the liquid is awake."""


def env_steps_per_second(obs_mode: str, steps: int, liquid: bool,
                         robot_visuals: str = "light",
                         liquid_scheme: str = fluid.DEFAULT_SCHEME) -> tuple[float, float]:
    """(control steps/s, seconds per reset) of one CPU env."""
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode=obs_mode,
                   control_mode="pd_joint_delta_pos", fluid=liquid, robot_visuals=robot_visuals,
                   liquid_scheme=liquid_scheme)
    env.reset(seed=0)
    start = time.perf_counter()
    for seed in (1, 2, 3):  # every reset of a single env rebuilds the scene
        env.reset(seed=seed)
    reset_s = (time.perf_counter() - start) / 3
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (steps + 10, *env.action_space.shape)).astype(np.float32)
    for a in actions[:10]:
        env.step(a)
    start = time.perf_counter()
    for a in actions[10:]:
        env.step(a)
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed, reset_s


def carry_steps_per_second(obs_mode: str, liquid_scheme: str) -> tuple[float, int]:
    """(control steps/s over the steps in which the liquid was integrated, their count) of the
    planner expert's episode on in_domain config 0, one CPU env, after one untimed episode."""
    from policies.expert import ExpertPolicy

    policy = ExpertPolicy()
    env = gym.make("FMB-CupTransport-v1", split="in_domain", obs_mode=obs_mode,
                   control_mode=policy.control_mode, liquid_scheme=liquid_scheme)
    # Two episodes, the second timed: the first compiles the liquid's kernels.
    for _ in range(2):
        obs, _ = env.reset(seed=0, options={"config_index": 0})
        policy.reset(env)
        liquid = env.unwrapped.liquid
        awake_seconds, awake_steps = 0.0, 0
        for step in range(MAX_EPISODE_STEPS):
            action = policy.act(obs, step)
            start = time.perf_counter()
            obs, *_ = env.step(action)
            elapsed = time.perf_counter() - start
            if liquid.sim.last_num_substeps > 0:
                awake_seconds += elapsed
                awake_steps += 1
    env.close()
    return (awake_steps / awake_seconds if awake_steps else 0.0), awake_steps


def asset_build_seconds(per_family: int) -> dict[str, dict[str, float]]:
    result = {}
    with tempfile.TemporaryDirectory() as cache:
        for family in CUP_FAMILIES:
            cold, warm = [], []
            for k in range(per_family):
                params = sample_cup_params(family, np.random.default_rng(k), "train")
                t0 = time.perf_counter()
                build_cup_asset(params, Path(cache))
                t1 = time.perf_counter()
                build_cup_asset(params, Path(cache))
                warm.append(time.perf_counter() - t1)
                cold.append(t1 - t0)
            result[family] = {"cold_s": float(np.median(cold)), "cached_s": float(np.median(warm))}
    return result


def main(args: Args) -> None:
    first, *others = args.liquid_schemes
    runs = [(mode, liquid, "light", first) for mode in args.obs_modes for liquid in (False, True)]
    runs += [(mode, True, "light", scheme) for mode in args.obs_modes for scheme in others]
    if args.compare_original_visuals:
        runs += [(mode, liquid, "original", first) for mode in args.obs_modes if mode != "state"
                 for liquid in (False, True)]
    results = {}
    for mode, liquid, visuals, scheme in runs:
        robot = " (original robot meshes)" if visuals == "original" else ""
        solver = f" ({scheme})" if liquid and len(args.liquid_schemes) > 1 else ""
        name = f"{mode}{'+liquid' if liquid else ''}{solver}{robot}"
        results[name] = env_steps_per_second(mode, args.steps, liquid, visuals, scheme)
    rates = {name: rate for name, (rate, _) in results.items()}
    base = next(iter(rates.values()))
    print("| obs mode | control steps/s | ratio to the first row | reset s |\n|---|---|---|---|")
    for name, (rate, reset_s) in results.items():
        print(f"| {name} | {rate:.1f} | {rate / base:.3f} | {reset_s:.2f} |")
    carried = {}
    if args.carry:
        print("\n| carried cup, liquid awake | control steps/s | ratio to the first row | steps |"
              "\n|---|---|---|---|")
        for mode in args.obs_modes:
            for scheme in args.liquid_schemes:
                carried[f"{mode}+liquid ({scheme})"] = carry_steps_per_second(mode, scheme)
        first_rate = next(iter(carried.values()))[0]
        for name, (rate, count) in carried.items():
            ratio = f"{rate / first_rate:.3f}" if first_rate > 0 else "n/a"
            print(f"| {name} | {rate:.1f} | {ratio} | {count} |")
    builds = asset_build_seconds(args.cups_per_family)
    print("\n| cup family | build (cold cache) ms | load (warm cache) ms |\n|---|---|---|")
    for family, t in builds.items():
        print(f"| {family} | {1e3 * t['cold_s']:.0f} | {1e3 * t['cached_s']:.1f} |")
    print(json.dumps({"env_steps_per_s": rates,
                      "carried_steps_per_s": {name: rate for name, (rate, _) in carried.items()},
                      "reset_s": {name: r for name, (_, r) in results.items()},
                      "asset_build": builds}))


if __name__ == "__main__":
    main(tyro.cli(Args))
