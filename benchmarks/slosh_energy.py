"""Where a free slosh's energy goes: the liquid's energy budget through the ring-down.

    python benchmarks/slosh_energy.py --radius 0.025 --fill 0.06 \\
        --variants base scorr_k=0,gradients=start

The cup of ``benchmarks/fluid_fidelity.py`` (settled, moved 5 mm along x over 0.1 s, then at
rest) rings down for ``--seconds``.  Every step splits the in-cup particles' kinetic energy
into a *coherent* part, that of the velocity field averaged over cubic bins of ``--bin``
edge (the slosh mode and any other smooth flow), and a *noise* part, the particles' kinetic
energy about their bin's mean (particle-scale motion, which no smooth flow carries).  The
potential energy is m g z summed, less its value at rest before the move.  A liquid whose
mode energy reappears as noise is scattering it (the particle arrangement is too rough);
one whose total energy falls as fast as the mode's is dissipating it (viscosity or the
solver's projection).  Printed per window: the total, coherent and noise kinetic energy and
the mechanical energy (all in uJ), and the fitted decay rates of each energy (1/s; a mode of
damping ratio zeta loses energy at 2 zeta omega).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

import fluid
from fluid import validation
from fluid.particles import IN_CUP
from fmb_tasks import cli

DT = validation.HOST_DT  # s, the env's physics step
MOVE_SECONDS = 0.1  # s, the half-cosine move that starts the ring-down
REST_WINDOW = 0.25  # s, the end of the settle whose kinetic energy is the liquid's at rest


@dataclass
class Args:
    variants: list[str] = field(default_factory=lambda: ["base"])
    radius: float = 0.035  # m, the cylinder's inner radius
    fill: float = 0.07  # m, the liquid's depth at rest
    spacing: float = 0.005  # m, particle spacing
    amplitude: float = 0.005  # m, the sideways move that starts the ring-down
    settle_seconds: float = 0.5  # s at rest before the move
    seconds: float = 2.0  # s of ring-down after the move
    bin: float = 0.01  # m, edge of the cubic bins that define the coherent velocity
    windows: int = 8  # the ring-down's table rows


def split_kinetic(x: NDArray, v: NDArray, mass: float, edge: float) -> tuple[float, float]:
    """(coherent, noise) kinetic energy (J) of particles at x with velocities v: the energy of
    the bin-mean velocity field and the energy about the bin means (they add up to the total)."""
    keys = np.floor(x / edge).astype(np.int64)
    _, bins, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    bins = bins.reshape(-1)
    mean = np.zeros((len(counts), 3))
    np.add.at(mean, bins, v)
    mean /= counts[:, None]
    about = np.zeros(len(counts))
    np.add.at(about, bins, ((v - mean[bins]) ** 2).sum(axis=1))
    # A bin mean of n noisy velocities keeps 1/n of their variance: n mean^2 overstates the
    # smooth field's n mu^2 by about / (n - 1), which is taken off (bins of one particle go
    # to the noise whole).
    single = counts == 1
    smooth = counts[:, None] * mean**2
    leak = np.where(single, 0.0, about / np.maximum(counts - 1, 1))
    coherent = 0.5 * mass * float(smooth[~single].sum() - leak.sum())
    return coherent, 0.5 * mass * float((v**2).sum()) - coherent


def decay_rate(t: NDArray, energy: NDArray) -> float:
    """Exponential decay rate (1/s) of a positive energy's trend, from a line through
    log(energy) over whole slosh-free samples (the trend, not its oscillation)."""
    keep = energy > 0
    if keep.sum() < 3:
        return math.nan
    return float(-np.polyfit(t[keep], np.log(energy[keep]), 1)[0])


def ring_down(args: Args, options: dict) -> dict[str, NDArray]:
    cavity = fluid.CupCavity.cylinder(radius=args.radius, height=args.fill + 0.05,
                                      wall_thickness=0.003)
    sim = fluid.Liquid(cavity, num_envs=1, fill_height=args.fill,
                       particle_spacing=args.spacing, cavity_offset=0.004, **options)
    validation.settle(sim, args.settle_seconds - REST_WINDOW, DT)
    mass = float(sim.liquid_mass()[0]) / float(sim.num_active()[0])
    at_rest = []
    for _ in range(int(round(REST_WINDOW / DT))):
        sim.step(np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), DT)
        x, v = sim.positions()[0], sim.velocities()[0]
        keep = np.isfinite(x[:, 0]) & (sim.particle_states()[0] == IN_CUP)
        at_rest.append(split_kinetic(x[keep], v[keep], mass, args.bin))
    x0 = sim.positions()[0]
    rest_potential = mass * validation.GRAVITY * float(x0[np.isfinite(x0[:, 0]), 2].sum())
    rows: dict[str, list[float]] = {k: [] for k in ("t", "coherent", "noise", "mechanical")}
    for k in range(int(round((MOVE_SECONDS + args.seconds) / DT))):
        t = (k + 1) * DT
        x_cup = args.amplitude * 0.5 * (1 - math.cos(math.pi * min(t / MOVE_SECONDS, 1.0)))
        sim.step(np.array([[x_cup, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), DT)
        if t <= MOVE_SECONDS:
            continue
        x, v = sim.positions()[0], sim.velocities()[0]
        keep = np.isfinite(x[:, 0]) & (sim.particle_states()[0] == IN_CUP)
        coherent, noise = split_kinetic(x[keep], v[keep], mass, args.bin)
        potential = mass * validation.GRAVITY * float(x[keep, 2].sum()) - rest_potential
        rows["t"].append(t - MOVE_SECONDS)
        rows["coherent"].append(coherent)
        rows["noise"].append(noise)
        rows["mechanical"].append(coherent + noise + potential)
    out = {k: np.array(v) for k, v in rows.items()}
    out["rest"] = np.array(at_rest).mean(axis=0)
    return out


def main(args: Args) -> None:
    variants = [(v, validation.solver_options(v)) for v in args.variants]
    theory = validation.first_mode_hz(args.radius, args.fill)
    print(f"cylinder R {args.radius * 100:.1f} cm, fill {args.fill * 100:.1f} cm, spacing "
          f"{args.spacing * 1000:.1f} mm, bins {args.bin * 1000:.0f} mm; theory f1 "
          f"{theory:.2f} Hz (2 omega = {4 * math.pi * theory:.1f}/s per unit zeta)")
    for name, options in variants:
        r = ring_down(args, options)
        edges = np.linspace(0.0, args.seconds, args.windows + 1)
        rest = r["rest"] * 1e6
        print(f"\n{name}\n{'window (s)':>12} {'KE coherent':>12} {'KE noise':>9} "
              f"{'noise share':>11} {'mechanical':>10}   (uJ, window means)")
        print(f"{'at rest':>12} {rest[0]:>12.1f} {rest[1]:>9.1f} {rest[1] / rest.sum():>11.1%}")
        for a, b in zip(edges[:-1], edges[1:]):
            w = (r["t"] > a) & (r["t"] <= b)
            coh, noi, mech = (float(r[k][w].mean()) * 1e6 for k in ("coherent", "noise",
                                                                      "mechanical"))
            print(f"{a:>5.2f}-{b:<6.2f} {coh:>12.1f} {noi:>9.1f} {noi / (coh + noi):>11.1%} "
                  f"{mech:>10.1f}")
        period = 1.0 / theory
        n = int(args.seconds / period)
        means = {k: np.array([r[k][(r["t"] > i * period) & (r["t"] <= (i + 1) * period)].mean()
                              for i in range(n)]) for k in ("coherent", "noise", "mechanical")}
        tc = (np.arange(n) + 0.5) * period
        rates = {k: decay_rate(tc, means[k]) for k in means}
        per_zeta = 4 * math.pi * theory
        print("decay rates over whole periods (1/s): "
              + ", ".join(f"{k} {rate:.2f}" for k, rate in rates.items())
              + f"; as zeta: coherent {rates['coherent'] / per_zeta:.3f}, mechanical "
              f"{rates['mechanical'] / per_zeta:.3f}")


if __name__ == "__main__":
    cli.run(main, Args)
