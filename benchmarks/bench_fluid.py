"""Throughput of the PBF liquid solver in particle-substeps per second (CPU by default).

Usage: python benchmarks/bench_fluid.py [--device cpu] [--steps 60] [--sizes 1000 2000 5000]
       [--repeats 3] [--baseline MODULE]
One substep = predict + neighbour search + all solver iterations + velocity/XSPH update.
``--baseline`` names another importable copy of the library (e.g. an older ``fluid`` copied to
a package ``fluid_old`` on PYTHONPATH); both are then timed alternately in this process and the
ratio of the medians is printed, which keeps the comparison fair on a noisy shared machine.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import statistics
import time
from types import ModuleType
from typing import Any

import numpy as np

import fluid


def make(lib: ModuleType, target: int, device: str) -> Any:
    spacing = 0.005
    radius = 0.045
    # Fill height giving ~target particles in one cup (volume = N s^3).
    fill = target * spacing**3 / (math.pi * radius**2)
    cav = lib.CupCavity.cylinder(radius, max(0.12, fill + 0.03))
    sim = lib.PBFFluid(cav, num_envs=1, fill_height=fill, particle_spacing=spacing,
                       device=device)
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    sim.reset(pose)
    for _ in range(10):  # warm-up: JIT compile + first settling
        sim.step(pose, 0.01)
    return sim


def run(sim: Any, steps: int) -> dict[str, float]:
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    sim.reset(pose)
    for _ in range(5):
        sim.step(pose, 0.01)
    substeps = 0
    t0 = time.perf_counter()
    for k in range(steps):
        p = pose.copy()
        p[0, 0] = 0.01 * math.sin(2 * math.pi * 1.0 * k * 0.01)  # gentle motion
        sim.step(p, 0.01)
        substeps += sim.last_num_substeps
    el = time.perf_counter() - t0
    n = int(sim.num_active()[0])
    return {"particles": n, "substeps": substeps, "seconds": el,
            "particle_substeps_per_s": n * substeps / el}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000, 5000])
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per size (median kept)")
    ap.add_argument("--baseline", default=None, help="module of a library copy to compare to")
    args = ap.parse_args()
    libs = {"fluid": fluid}
    if args.baseline:
        libs[args.baseline] = importlib.import_module(args.baseline)
    rows = []
    for n in args.sizes:
        sims = {name: make(lib, n, args.device) for name, lib in libs.items()}
        rates: dict[str, list[float]] = {name: [] for name in libs}
        last: dict[str, dict[str, float]] = {}
        for _ in range(args.repeats):
            for name, sim in sims.items():  # alternate, so load changes hit both alike
                last[name] = run(sim, args.steps)
                rates[name].append(last[name]["particle_substeps_per_s"])
        for name in libs:
            rows.append({"lib": name, **last[name],
                         "particle_substeps_per_s": statistics.median(rates[name]),
                         "runs": rates[name]})
    print(f"{'lib':>12} {'particles':>10} {'substeps':>9} {'particle-substeps/s':>20} "
          f"{'ratio':>6}")
    base = {r["particles"]: r for r in rows if r["lib"] == args.baseline}
    for r in rows:
        b = base.get(r["particles"])
        ratio = f"{r['particle_substeps_per_s'] / b['particle_substeps_per_s']:>6.2f}" if b else ""
        print(f"{r['lib']:>12} {r['particles']:>10d} {r['substeps']:>9d} "
              f"{r['particle_substeps_per_s']:>20.3e} {ratio}")
    print(json.dumps({"device": args.device, "results": rows}))


if __name__ == "__main__":
    main()
