"""Throughput of the PBF liquid solver in particle-substeps per second (CPU by default).

Usage: python benchmarks/bench_fluid.py [--device cpu] [--steps 60] [--sizes 1000 2000 5000]
One substep = predict + neighbour search + all solver iterations + velocity/XSPH update.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

import fluid


def run(target: int, device: str, steps: int) -> dict[str, float]:
    spacing = 0.005
    radius = 0.045
    # Fill height giving ~target particles in one cup (volume = N s^3).
    fill = target * spacing**3 / (math.pi * radius**2)
    cav = fluid.CupCavity.cylinder(radius, max(0.12, fill + 0.03))
    sim = fluid.PBFFluid(cav, num_envs=1, fill_height=fill, particle_spacing=spacing,
                         device=device)
    pose = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    sim.reset(pose)
    for _ in range(10):  # warm-up: JIT compile + first settling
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
    args = ap.parse_args()
    rows = [run(n, args.device, args.steps) for n in args.sizes]
    print(f"{'particles':>10} {'substeps':>9} {'seconds':>8} {'particle-substeps/s':>20}")
    for r in rows:
        print(f"{r['particles']:>10d} {r['substeps']:>9d} {r['seconds']:>8.3f} "
              f"{r['particle_substeps_per_s']:>20.3e}")
    print(json.dumps({"device": args.device, "results": rows}))


if __name__ == "__main__":
    main()
