"""The liquid against linear sloshing theory, per solver setting, side by side in one run.

    python benchmarks/fluid_fidelity.py --variants base xsph=0 iterations=6 \\
        "substep=0.001667" --radius 0.035 --fill 0.07

For each variant (``base`` or ``key=value[,key=value]`` of ``fluid.Liquid`` arguments, as
``fluid.validation.solver_options`` reads them; e.g. ``scheme=wcsph,density=continuity``)
a cylinder of radius R filled to h is settled, then rung down and accelerated as in
``fluid.validation``: first-mode frequency and damping ratio against w^2 = g k tanh(k h),
k = 1.8412 / R, and the steady-acceleration surface tilt against atan(a / g).  A decay that
is not one (liquid boiled over, or no damped cosine fits) is printed as unstable.
Beside the measured damping ratio: what the variant's viscosity alone gives the mode
(``fluid.validation.viscous_damping_ratio``, free-slip walls).  With ``--swirl``, also the
decay rate of a vertically sheared swirl (``fluid.validation.swirl_decay``) against viscous
theory nu (pi / d)^2: the liquid's numerical shear dissipation.

Every figure is printed beside its theory; nothing is timed.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Any, Protocol

import fluid
from fluid import validation
from fmb_tasks import cli

DT = validation.HOST_DT  # s, the env's physics step
# The columns of ``decay_columns``; benchmarks/reference_sph.py prints the same ones.
DECAY_HEADER = f"{'f1 (Hz)':>8} {'theory':>7} {'error':>7} {'zeta':>6}"


@dataclass
class Args:
    variants: list[str] = field(default_factory=lambda: ["base"])
    radius: float = 0.035
    fill: float = 0.07
    spacing: float = 0.005
    acceleration: float = 2.0
    decay_seconds: float = 2.0
    amplitude: float = 0.005  # m, the sideways move that starts the free decay
    settle_seconds: float = 0.5  # s at rest before the measurements
    tilt: bool = True  # also measure the steady-acceleration surface tilt
    swirl: bool = False  # also measure the sheared swirl's decay rate
    dt: float = DT  # s, the host step the liquid is stepped with (its substeps follow)
    tilt_fills: int = 1
    """Fresh fills the tilt is averaged over, each settled a little longer: one reading of a
    lightly damped liquid in a 2.5 cm cup spreads by about 1 deg (docs/liquid.md)."""


class DecayFigures(Protocol):
    """What ``decay_columns`` reads: a ``validation.Decay``, or a row that copied its figures."""

    frequency_hz: float
    theory_hz: float
    damping_ratio: float
    spilled_fraction: float

    @property
    def clean(self) -> bool: ...


def decay_columns(decay: DecayFigures) -> str:
    """f1, its theory, the error and zeta under ``DECAY_HEADER``; a decay that was not a damped
    oscillation as unstable with its spilled fraction instead (its fitted figures mean
    nothing)."""
    if not decay.clean:
        return f"{'unstable: spilled ' + format(decay.spilled_fraction, '.1%'):>31}"
    error = decay.frequency_hz / decay.theory_hz - 1
    return (f"{decay.frequency_hz:>8.2f} {decay.theory_hz:>7.2f} {error:>+7.1%} "
            f"{decay.damping_ratio:>6.3f}")


def _settled(args: Args, options: dict[str, Any]) -> fluid.LiquidSolver:
    cavity = fluid.CupCavity.cylinder(radius=args.radius, height=args.fill + 0.05,
                                      wall_thickness=0.003)
    sim = fluid.Liquid(cavity, num_envs=1, fill_height=args.fill,
                       particle_spacing=args.spacing, cavity_offset=0.004, **options)
    validation.settle(sim, args.settle_seconds, args.dt)
    return sim


def _mean_tilt(sim: fluid.LiquidSolver, args: Args) -> float:
    """The steady-acceleration tilt (deg), the mean over ``tilt_fills`` fills."""
    tilts = [tilt for tilt, _ in validation.steady_tilts(
        sim, args.radius, args.acceleration, args.dt, args.tilt_fills, args.settle_seconds)]
    mean = statistics.fmean(tilts)
    if len(tilts) > 1:
        print(f"  tilts {', '.join(f'{t:.2f}' for t in tilts)} deg: mean {mean:.2f}, "
              f"std {statistics.stdev(tilts):.2f}", flush=True)
    return mean


def main(args: Args) -> None:
    if args.tilt_fills < 1:
        raise ValueError(f"--tilt-fills must be >= 1, got {args.tilt_fills}")
    variants = [(v, validation.solver_options(v)) for v in args.variants]
    rows = []
    for name, options in variants:
        sim = _settled(args, options)
        decay = validation.free_decay(sim, args.radius, args.amplitude, args.decay_seconds, args.dt)
        tilt = _mean_tilt(sim, args) if args.tilt else math.nan
        swirl = math.nan
        if args.swirl:
            try:
                swirl = validation.swirl_decay(sim, args.radius)
            except RuntimeError as error:  # gone within a few steps: printed as nan
                print(f"{name}: swirl not measured: {error}", flush=True)
        viscosity = options.get("viscosity", fluid.WATER_VISCOSITY)
        rows.append((name, decay, tilt, swirl, viscosity))
        print(f"{name}: {decay} tilt {tilt:.2f} deg swirl {swirl:.3f} 1/s", flush=True)
    print(f"\ncylinder R = {args.radius * 100:.1f} cm, fill {args.fill * 100:.1f} cm, spacing "
          f"{args.spacing * 1000:.1f} mm, a = {args.acceleration} m/s^2")
    print(f"{'variant':>28} {DECAY_HEADER} {'viscous':>7} {'tilt (deg)':>10} {'theory':>7} "
          f"{'swirl (1/s)':>11} {'viscous':>7}")
    theory_tilt = validation.surface_tilt_deg(args.acceleration)
    for name, d, tilt, swirl, viscosity in rows:
        zeta_theory = validation.viscous_damping_ratio(args.radius, args.fill, viscosity)
        swirl_theory = validation.viscous_swirl_rate(viscosity, args.fill)
        print(f"{name:>28} {decay_columns(d)} {zeta_theory:>7.4f} {tilt:>10.2f} "
              f"{theory_tilt:>7.2f} {swirl:>11.3f} {swirl_theory:>7.3f}")


if __name__ == "__main__":
    cli.run(main, Args)
