"""Static tilt against geometry: when a cup starts to lose liquid, and how much it loses.

    python benchmarks/spill_onset.py --solvers scheme=pbf base

For one cup of each family (the train distribution's first draw) filled to ``--fill-fraction``
of its cavity, geometry gives the tilt at which the level surface reaches the rim
(``fluid.validation.spill_onset_deg``; for a cylinder atan((H - h) / R)) and the fraction lost
beyond it.  Each solver tilts the cup there slowly (smoothstep over 1.5 s), holds it 1.5 s, and
its spilled fraction is printed beside geometry's, at the onset minus ``--below`` degrees
(geometry: nothing) and plus ``--above`` degrees.  Past the onset geometry is also given with
the surface one particle spacing above the lip, where a particle liquid's top layer stays
(``docs/liquid.md``).  Each solver is ``base`` or ``key=value[,key=value]`` of ``fluid.Liquid``
arguments (``fluid.validation.solver_options``).  Nothing is timed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import fluid
from fluid import validation
from fmb_tasks import cli
from fmb_tasks.assets.cups import CUP_FAMILIES, build_cup_asset, sample_cup_params
from fmb_tasks.envs.liquid import cavity_of

DT = validation.HOST_DT  # s, the env's physics step


@dataclass
class Args:
    solvers: list[str] = field(default_factory=lambda: ["base"])
    fill_fraction: float = 0.7
    """Fill height over cavity height (the splits draw 0.5-0.7)."""
    below: float = 5.0
    """Degrees under the geometric onset for the no-spill check."""
    above: float = 10.0
    """Degrees over the onset for the spill-amount check."""
    spacing: float = 0.005


def family_cups(fill_fraction: float) -> list[tuple[str, fluid.CupCavity, float, float]]:
    """(family, cavity, cavity floor z, fill height) of each family's first train draw."""
    cups = []
    for family in CUP_FAMILIES:
        asset = build_cup_asset(sample_cup_params(family, np.random.default_rng(0), "train"))
        cavity = cavity_of(asset)
        cups.append((family, cavity, asset.cavity_floor_z, fill_fraction * cavity.rim_height))
    return cups


def solver_for(cups: list, options: dict[str, Any], spacing: float) -> fluid.LiquidSolver:
    """One solver (one compile) with room for every cup."""
    capacity = max(len(c.lattice_fill(f, spacing)) for _, c, _, f in cups)
    points = max(len(c.inner_polyline()) for _, c, _, _ in cups)
    _, first, floor, fill = cups[0]
    return fluid.Liquid(first, fill_height=fill, particle_spacing=spacing,
                        cavity_offset=floor, particle_capacity=capacity,
                        profile_capacity=points, **options)


def measured_spill(sim: fluid.LiquidSolver, cavity: fluid.CupCavity, floor: float, fill: float,
                   tilt_deg: float) -> float:
    sim.set_cavities(cavity, floor)
    validation.settle(sim, 0.5, DT, fill_height=fill)
    return validation.static_tilt_spill(sim, tilt_deg, dt=DT)


def main(args: Args) -> None:
    solvers = {name: validation.solver_options(name) for name in args.solvers}
    cups = family_cups(args.fill_fraction)
    rows = []
    for family, cavity, floor, fill in cups:
        onset = validation.spill_onset_deg(cavity, fill)
        over = min(onset + args.above, 85.0)
        expected = validation.spill_fraction_expected(cavity, fill, math.radians(over))
        one_layer = validation.spill_fraction_expected(cavity, fill, math.radians(over),
                                                       head=args.spacing)
        rows.append([family, cavity, floor, fill, onset, over, expected, one_layer])
    measured = {}
    for scheme, options in solvers.items():
        sim = solver_for(cups, options, args.spacing)
        for family, cavity, floor, fill, onset, over, _, _ in rows:
            below = measured_spill(sim, cavity, floor, fill, onset - args.below)
            above = measured_spill(sim, cavity, floor, fill, over)
            measured[scheme, family] = (below, above)
            print(f"{scheme} {family}: {below:.4f} at {onset - args.below:.1f} deg, "
                  f"{above:.4f} at {over:.1f} deg", flush=True)
    print(f"\nfill {args.fill_fraction:.0%} of the cavity, spacing {args.spacing * 1e3:.1f} mm")
    head = " | ".join(f"{s}: spilled below / above" for s in solvers)
    print(f"| family | rim R (cm) | rim H (cm) | fill (cm) | onset (deg) | above (deg) | "
          f"geometry above | surface a spacing over the lip | {head} |")
    print("|---" * (8 + len(solvers)) + "|")
    for family, cavity, _, fill, onset, over, expected, one_layer in rows:
        cells = " | ".join(f"{measured[s, family][0]:.1%} / {measured[s, family][1]:.1%}"
                           for s in solvers)
        print(f"| {family} | {cavity.rim_radius * 100:.2f} | {cavity.rim_height * 100:.2f} | "
              f"{fill * 100:.2f} | {onset:.1f} | {over:.1f} | {expected:.1%} | "
              f"{one_layer:.1%} | {cells} |")


if __name__ == "__main__":
    cli.run(main, Args)
