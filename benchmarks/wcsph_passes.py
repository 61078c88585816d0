"""Where a WCSPH substep spends its time: each pass of ``layout_wcsph.py`` timed on its own.

    python benchmarks/wcsph_passes.py [--particles 2000] [--repeats 5] [--calls 50]

A cylinder of about ``particles`` particles (R 4.5 cm, 5 mm spacing) is settled, then each
pass of one substep is wrapped in a kernel of its own and called ``calls`` times in a row,
alternating the passes ``repeats`` times; the median per call is printed beside the whole
substep.  The liquid's state drifts while the passes repeat (a force pass applied 50 times
moves it), which changes the work per pass little; nothing here is a physics figure.  The
passes run serially as in the env (the "half" layout), so one core's speed decides them.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass

import numpy as np
import taichi as ti

import fluid
from fmb_tasks import cli

SPACING = 0.005  # m
RADIUS = 0.045  # m
SUBSTEP = 0.001  # s, a substep of about WCSPH's acoustic limit at the defaults


@dataclass
class Args:
    particles: int = 2000
    repeats: int = 5  # alternations of all passes (median kept)
    calls: int = 50  # calls of one pass per timing


def main(args: Args) -> None:
    if args.particles < 100 or args.repeats < 1 or args.calls < 1:
        raise ValueError("--particles must be >= 100 and --repeats, --calls >= 1")
    fill = args.particles * SPACING**3 / (math.pi * RADIUS**2)
    cavity = fluid.CupCavity.cylinder(RADIUS, fill + 0.03)
    sim = fluid.Liquid(cavity, num_envs=1, fill_height=fill, particle_spacing=SPACING,
                       scheme="wcsph")
    rest = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
    sim.reset(rest)
    for _ in range(20):
        sim.step(rest, 0.01)
    loops = sim.loops
    dt = SUBSTEP

    @ti.kernel
    def neighbours():
        loops.predict_and_find_neighbours(0, dt, loops.grid.inverse_cell_size())

    @ti.kernel
    def pair_lists():
        loops.build_pair_lists()

    @ti.kernel
    def force():
        loops.for_each_row(loops.force_row, 0, dt)

    @ti.kernel
    def density_rate():
        loops.for_each_row(loops.density_rate_row, 0, dt)

    @ti.kernel
    def substep():
        loops.substep_body(0, dt)

    passes = {"prediction + neighbour grid": neighbours, "pair lists within h": pair_lists,
              "force, boundary, velocity bookkeeping": force,
              "density rate (delta-SPH) + commit": density_rate}
    timed = {**passes, "whole substep": substep}
    for kernel in timed.values():  # compile
        kernel()
    ti.sync()
    times: dict[str, list[float]] = {name: [] for name in timed}
    for _ in range(args.repeats):
        for name, kernel in timed.items():
            start = time.perf_counter()
            for _ in range(args.calls):
                kernel()
            ti.sync()
            times[name].append((time.perf_counter() - start) / args.calls)
    pairs = int(loops.pair_start.to_numpy()[-1])
    whole = statistics.median(times["whole substep"])
    total = sum(statistics.median(times[name]) for name in passes)
    print(f"WCSPH, {sim.N} particles, {pairs} pairs (each once), kernel radius "
          f"{sim.config.smoothing_ratio:g} spacings")
    print(f"{'pass':34s} {'ms':>7s} {'share of the passes':>20s}")
    for name in passes:
        t = statistics.median(times[name])
        print(f"{name:34s} {t * 1e3:7.3f} {t / total:20.0%}")
    print(f"{'sum of the passes':34s} {total * 1e3:7.3f}")
    print(f"{'whole substep (one kernel)':34s} {whole * 1e3:7.3f}")


if __name__ == "__main__":
    cli.run(main, Args)
