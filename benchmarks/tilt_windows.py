"""The free surface under a steady sideways acceleration, window by window, per solver setting.

    python benchmarks/tilt_windows.py --variants scheme=pbf base --radius 0.035 --fill 0.07

``fluid.validation.steady_tilt`` (the check in ``fluid_fidelity.py`` and the tests) ramps the
acceleration in over 0.3 s and averages the surface slope over 0.9-1.5 s.  A liquid that
damps its slosh as little as water still rings then, and one 0.6 s window can sit a degree
off.  Here the acceleration a (1 - cos(pi t / T)) / 2 comes in smoothly over ``ramp_seconds``
T, which excites the first mode far less, and the mean surface tilt (atan of the fitted
slope, as in ``steady_tilt``) is printed for each of ``windows`` successive windows after
the ramp, with the spread within each, beside atan(a / g).  Settled windows that agree with
each other measure the steady surface; a drift from window to window means the transient is
not over.  Nothing is timed.

The cup keeps speeding up, by a every second, and the check stops measuring the steady
surface past a few m/s (1 s windows after a 1 s ramp at 2 m/s^2: from the third window on,
at 5-9 m/s and 6-25 m from the start, the surface read 16-45 deg in every scheme), so the
run is refused where the cup would end faster than ``MAX_CUP_SPEED``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import fluid
from fluid import validation
from fmb_tasks import cli

DT = validation.HOST_DT  # s, the env's physics step
MAX_CUP_SPEED = 4.0  # m/s at the end of the last window (the defaults end at 4 m/s)


@dataclass
class Args:
    variants: list[str] = field(default_factory=lambda: ["base"])
    radius: float = 0.035  # m
    fill: float = 0.07  # m
    spacing: float = 0.005  # m
    acceleration: float = 2.0  # m/s^2
    ramp_seconds: float = 1.0  # s, the raised-cosine ramp of the acceleration
    window_seconds: float = 0.5  # s per averaging window
    windows: int = 3
    settle_seconds: float = 1.0  # s at rest first


def window_tilts(sim: fluid.LiquidSolver, args: Args) -> list[tuple[float, float]]:
    """(mean, std) of the surface tilt in degrees over each window after the ramp."""
    velocity = position = 0.0
    steps = int(round((args.ramp_seconds + args.windows * args.window_seconds) / DT))
    times, tilts = [], []
    for k in range(steps):
        t = (k + 1) * DT
        u = min(t, args.ramp_seconds) / args.ramp_seconds
        velocity += args.acceleration * 0.5 * (1.0 - math.cos(math.pi * u)) * DT
        position += velocity * DT
        sim.step(np.array([[position, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), DT)
        if t > args.ramp_seconds:
            times.append(t - args.ramp_seconds)
            slope = validation.surface_slope(sim, args.radius, position)
            tilts.append(math.degrees(math.atan(-slope)))
    times_a, tilts_a = np.array(times), np.array(tilts)
    out = []
    for w in range(args.windows):
        inside = (times_a > w * args.window_seconds) & (times_a <= (w + 1) * args.window_seconds)
        out.append((float(tilts_a[inside].mean()), float(tilts_a[inside].std())))
    return out


def main(args: Args) -> None:
    if args.ramp_seconds <= 0 or args.window_seconds <= DT or args.windows < 1:
        raise ValueError("--ramp-seconds must be > 0, --window-seconds > 0.005 and "
                         "--windows >= 1")
    end_speed = args.acceleration * (args.ramp_seconds / 2 + args.windows * args.window_seconds)
    if end_speed > MAX_CUP_SPEED:
        raise ValueError(f"the cup would end at {end_speed:.1f} m/s; keep --acceleration x "
                         f"(--ramp-seconds / 2 + --windows x --window-seconds) <= "
                         f"{MAX_CUP_SPEED} m/s")
    variants = [(v, validation.solver_options(v)) for v in args.variants]
    theory = validation.surface_tilt_deg(args.acceleration)
    cavity = fluid.CupCavity.cylinder(radius=args.radius, height=args.fill + 0.05,
                                      wall_thickness=0.003)
    rows = []
    for name, options in variants:
        sim = fluid.Liquid(cavity, num_envs=1, fill_height=args.fill,
                           particle_spacing=args.spacing, cavity_offset=0.004, **options)
        validation.settle(sim, args.settle_seconds, DT)
        rows.append((name, window_tilts(sim, args)))
    print(f"cylinder R = {args.radius * 100:.1f} cm, fill {args.fill * 100:.1f} cm, spacing "
          f"{args.spacing * 1000:.1f} mm, a = {args.acceleration} m/s^2 ramped in over "
          f"{args.ramp_seconds} s; theory atan(a/g) = {theory:.2f} deg")
    width = max(len(name) for name, _ in rows)
    heads = [f"{w * args.window_seconds:.1f}-{(w + 1) * args.window_seconds:.1f} s"
             for w in range(args.windows)]
    print(f"{'variant':>{width}}  " + "  ".join(f"{h:>18}" for h in heads))
    for name, tilts in rows:
        cells = [f"{mean:6.2f} (std {std:4.2f})" for mean, std in tilts]
        print(f"{name:>{width}}  " + "  ".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    cli.run(main, Args)
