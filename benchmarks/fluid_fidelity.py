"""The liquid against linear sloshing theory, per solver setting, side by side in one run.

    python benchmarks/fluid_fidelity.py --variants base xsph=0 iterations=6 \\
        "substep=0.001667" --radius 0.035 --fill 0.07

For each variant (``name`` or ``key=value[,key=value]`` of ``PBFFluid`` arguments, with
``substep`` short for ``max_substep_dt`` and ``xsph`` for ``xsph_viscosity``) a cylinder of
radius R filled to h is settled, then:

* **first slosh mode, free decay.** The cup moves 5 mm sideways (half cosine, 0.1 s) and
  stops; the liquid's centre of mass relative to the cup rings down.  A damped cosine fitted
  to it gives the frequency and the damping ratio zeta.  Theory: w^2 = g k tanh(k h),
  k = 1.8412 / R (the first antisymmetric mode of an upright cylinder), and for water in a
  cup this size zeta is about 0.01.
* **surface tilt under a steady horizontal acceleration** a (ramped in over 0.3 s): the slope
  of volume-based column heights, averaged over 0.6 s of steady acceleration.  Theory:
  atan(a / g).

Every figure is printed beside its theory; nothing is timed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import fluid
from fmb_tasks import cli

GRAVITY = 9.81
ALIASES = {"substep": "max_substep_dt", "xsph": "xsph_viscosity", "iterations":
           "solver_iterations"}
INTEGER_OPTIONS = ("solver_iterations",)
DT = 0.005  # s, one step of the host (the env's physics step)


@dataclass
class Args:
    variants: list[str] = field(default_factory=lambda: ["base"])
    radius: float = 0.035
    fill: float = 0.07
    spacing: float = 0.005
    acceleration: float = 2.0
    decay_seconds: float = 2.0
    amplitude: float = 0.005  # m, the sideways move that starts the free decay
    tilt: bool = True  # also measure the steady-acceleration surface tilt


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    if text == "base":
        return text, {}
    options: dict[str, Any] = {}
    for item in text.split(","):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"variant {text!r}: each item must be KEY=VALUE (or 'base')")
        key = ALIASES.get(key, key)
        options[key] = int(value) if key in INTEGER_OPTIONS else float(value)
    return text, options


def _identity(x: float = 0.0) -> np.ndarray:
    return np.array([[x, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])


def _settled(args: Args, options: dict[str, Any]) -> fluid.PBFFluid:
    cavity = fluid.CupCavity.cylinder(radius=args.radius, height=args.fill + 0.05,
                                      wall_thickness=0.003)
    sim = fluid.PBFFluid(cavity, num_envs=1, fill_height=args.fill,
                         particle_spacing=args.spacing, cavity_offset=0.004, **options)
    sim.reset(_identity())
    for _ in range(int(0.5 / DT)):
        sim.step(_identity(), DT)
    return sim


def _depth(sim: fluid.PBFFluid, radius: float) -> float:
    return float(sim.num_active()[0]) * sim.spacing**3 / (math.pi * radius**2)


def free_decay(sim: fluid.PBFFluid, args: Args) -> dict[str, float]:
    from scipy.optimize import curve_fit

    state = sim.state_dict()
    amplitude, t_move = args.amplitude, 0.1
    times, com = [], []
    for k in range(int((t_move + args.decay_seconds) / DT)):
        t = (k + 1) * DT
        x_cup = amplitude * 0.5 * (1 - math.cos(math.pi * min(t / t_move, 1.0)))
        sim.step(_identity(x_cup), DT)
        x = sim.positions()[0]
        x = x[np.isfinite(x[:, 0])]
        times.append(t)
        com.append(float(x[:, 0].mean()) - x_cup)
    spilled = float(sim.spilled_fraction()[0])
    sim.load_state_dict(state)
    t, y = np.array(times), np.array(com)
    keep = t > t_move + 0.02
    t, y = t[keep] - t[keep][0], y[keep]
    k_wave = 1.8412 / args.radius
    omega0 = math.sqrt(GRAVITY * k_wave * math.tanh(k_wave * _depth(sim, args.radius)))

    def ring(t: np.ndarray, a: float, decay: float, omega: float, phase: float,
             offset: float) -> np.ndarray:
        return a * np.exp(-decay * t) * np.cos(omega * t + phase) + offset

    guess = [float(np.abs(y - y.mean()).max()), 1.0, omega0, 0.0, float(y.mean())]
    params, _ = curve_fit(ring, t, y, p0=guess, maxfev=20000)
    a, decay, omega_d, _, _ = params
    omega_n = math.hypot(omega_d, decay)
    return {"frequency_hz": abs(omega_d) / (2 * math.pi),
            "theory_hz": omega0 / (2 * math.pi),
            "damping_ratio": decay / omega_n,
            "fit_rms_over_amplitude": float(np.sqrt(np.mean((ring(t, *params) - y) ** 2))
                                            / max(abs(a), 1e-12)),
            "spilled_fraction": spilled}


def is_clean_decay(slosh: dict[str, float]) -> bool:
    """Whether the free decay is a damped oscillation at all: no liquid left the cup and a
    damped cosine explains the centre of mass (an unstable setting boils over or drifts, and
    a fit to that returns numbers that mean nothing)."""
    return (slosh["spilled_fraction"] < 1e-3 and slosh["fit_rms_over_amplitude"] < 0.2
            and slosh["damping_ratio"] > 0)


def _column_slope(x_local: np.ndarray, radius: float, spacing: float) -> float:
    edges = np.arange(-radius + spacing, radius - spacing + 1e-9, spacing)
    centres, heights = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (x_local[:, 0] >= lo) & (x_local[:, 0] < hi)
        c = 0.5 * (lo + hi)
        centres.append(c)
        heights.append(inside.sum() * spacing**2 / (2.0 * math.sqrt(radius**2 - c**2)))
    return float(np.polyfit(centres, heights, 1)[0])


def steady_tilt(sim: fluid.PBFFluid, args: Args) -> dict[str, float]:
    state = sim.state_dict()
    a, ramp = args.acceleration, 0.3

    def position(t: float) -> float:
        if t < ramp:
            return a * t**3 / (6 * ramp)
        return a * ramp**2 / 6 + a * ramp / 2 * (t - ramp) + 0.5 * a * (t - ramp) ** 2

    slopes = []
    for k in range(int(1.5 / DT)):
        t = (k + 1) * DT
        x_cup = position(t)
        sim.step(_identity(x_cup), DT)
        if t > 0.9:
            x = sim.positions()[0]
            x = x[np.isfinite(x[:, 0])]
            x[:, 0] -= x_cup
            slopes.append(_column_slope(x, args.radius, args.spacing))
    sim.load_state_dict(state)
    return {"tilt_deg": math.degrees(math.atan(-float(np.mean(slopes)))),
            "theory_deg": math.degrees(math.atan(a / GRAVITY))}


def main(args: Args) -> None:
    variants = [parse_variant(v) for v in args.variants]
    rows = []
    for name, options in variants:
        sim = _settled(args, options)
        tilt = steady_tilt(sim, args) if args.tilt else {"tilt_deg": math.nan,
                                                          "theory_deg": math.nan}
        rows.append((name, free_decay(sim, args), tilt))
        slosh, tilt = rows[-1][1:]
        print(f"{name}: {slosh} {tilt}", flush=True)
    print(f"\ncylinder R = {args.radius * 100:.1f} cm, fill {args.fill * 100:.1f} cm, spacing "
          f"{args.spacing * 1000:.1f} mm, a = {args.acceleration} m/s^2")
    print(f"{'variant':>28} {'f1 (Hz)':>8} {'theory':>7} {'error':>7} {'zeta':>6} "
          f"{'tilt (deg)':>10} {'theory':>7}")
    for name, slosh, tilt in rows:
        error = slosh["frequency_hz"] / slosh["theory_hz"] - 1
        decay = (f"{slosh['frequency_hz']:>8.2f} {slosh['theory_hz']:>7.2f} {error:>+7.1%} "
                 f"{slosh['damping_ratio']:>6.3f}" if is_clean_decay(slosh) else
                 f"{'unstable: spilled ' + format(slosh['spilled_fraction'], '.1%'):>31}")
        print(f"{name:>28} {decay} {tilt['tilt_deg']:>10.2f} {tilt['theory_deg']:>7.2f}")


if __name__ == "__main__":
    cli.run(main, Args)
