"""Throughput of the liquid solver in particle-substeps per second (CPU by default).

Usage: python benchmarks/bench_fluid.py [--device cpu] [--steps 60] [--sizes 1000 2000 5000]
       [--repeats 3] [--baseline MODULE] [--solvers scheme=pbf scheme=wcsph ...]
One substep = predict + neighbour search + all solver iterations + velocity/XSPH update.
``--baseline`` names another importable copy of the library (e.g. an older ``fluid`` copied to
a package ``fluid_old`` on PYTHONPATH); ``--solvers`` lists solver settings (``base`` or
``key=value,...`` of ``fluid.Liquid`` arguments, ``fluid.validation.solver_options``).  Every
library and setting is timed alternately in this process and the ratio of the medians to the
first row of each size is printed, which keeps the comparison fair on a noisy shared machine.
Since schemes take different substeps, the ratio is also given for simulated seconds per
wall-clock second (``sim_s_per_s``), the cost the env pays.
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
from fluid import validation


def make(lib: ModuleType, target: int, device: str, options: dict[str, Any]) -> Any:
    spacing = 0.005
    radius = 0.045
    # Fill height giving ~target particles in one cup (volume = N s^3).
    fill = target * spacing**3 / (math.pi * radius**2)
    cav = lib.CupCavity.cylinder(radius, max(0.12, fill + 0.03))
    # A baseline copy older than ``fluid.Liquid`` takes every option on ``PBFFluid``.
    solver = getattr(lib, "Liquid", None) or lib.PBFFluid
    sim = solver(cav, num_envs=1, fill_height=fill, particle_spacing=spacing, device=device,
                 **options)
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
            "particle_substeps_per_s": n * substeps / el, "sim_s_per_s": steps * 0.01 / el}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000, 5000])
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per size (median kept)")
    ap.add_argument("--baseline", default=None, help="module of a library copy to compare to")
    ap.add_argument("--solvers", nargs="+", default=["base"],
                    help="solver settings: base or key=value,... of fluid.Liquid arguments")
    args = ap.parse_args()
    libs = {"fluid": fluid}
    if args.baseline:
        libs[args.baseline] = importlib.import_module(args.baseline)
    # The baseline's rows first: ratios are to the first row of each size.
    setups = {(lib if len(args.solvers) == 1 else f"{lib}:{solver}"):
              (libs[lib], validation.solver_options(solver))
              for lib in reversed(list(libs)) for solver in args.solvers}
    rows = []
    for n in args.sizes:
        sims = {name: make(lib, n, args.device, options)
                for name, (lib, options) in setups.items()}
        rates: dict[str, list[float]] = {name: [] for name in setups}
        speeds: dict[str, list[float]] = {name: [] for name in setups}
        last: dict[str, dict[str, float]] = {}
        for _ in range(args.repeats):
            for name, sim in sims.items():  # alternate, so load changes hit all alike
                last[name] = run(sim, args.steps)
                rates[name].append(last[name]["particle_substeps_per_s"])
                speeds[name].append(last[name]["sim_s_per_s"])
        for name in setups:
            rows.append({"lib": name, **last[name],
                         "particle_substeps_per_s": statistics.median(rates[name]),
                         "sim_s_per_s": statistics.median(speeds[name]), "runs": rates[name]})
    width = max(12, *(len(name) for name in setups))
    print(f"{'lib':>{width}} {'particles':>10} {'substeps':>9} {'particle-substeps/s':>20} "
          f"{'ratio':>6} {'sim s/s':>8} {'ratio':>6}")
    first: dict[int, dict[str, Any]] = {}
    for r in rows:
        b = first.setdefault(r["particles"], r)
        print(f"{r['lib']:>{width}} {r['particles']:>10d} {r['substeps']:>9d} "
              f"{r['particle_substeps_per_s']:>20.3e} "
              f"{r['particle_substeps_per_s'] / b['particle_substeps_per_s']:>6.2f} "
              f"{r['sim_s_per_s']:>8.3f} {r['sim_s_per_s'] / b['sim_s_per_s']:>6.2f}")
    print(json.dumps({"device": args.device, "results": rows}))


if __name__ == "__main__":
    main()
