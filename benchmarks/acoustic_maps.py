"""Stability of WCSPH's acoustic step on one mode, explicit against Jacobi-swept implicit.

    python benchmarks/acoustic_maps.py --diagonal 1.1 --w-dt 0.3 1 1.5 2 2.5 3

One acoustic mode of the pressure operator, with eigenvalue w^2 (rad/s squared), in units of
the substep dt: v* = v - (w dt)^2 rho is the force pass with the old density, and the step
ends with rho^(n+1) = rho^n + v^(n+1) (the continuity equation with the new velocities).
``--diagonal`` is X = (c dt)^2 a_ii, the backward-Euler system's diagonal (a_ii =
|sum_j grad W~_ij|^2 + sum_j |grad W~_ij|^2; 1.1 in the bulk at c 3.5 m/s, 3.33 ms, 5 mm and
the 2.4-spacing kernel).  The schemes:

* ``explicit``: v^(n+1) = v*, symplectic Euler, neutral for w dt <= 2;
* ``scaled``: the density rate divided by 1 + X and no velocity correction, rho^(n+1) =
  rho^n + v* / (1 + X): neutral to w dt = 2 sqrt(1 + X), which is the explicit step with
  w / sqrt(1 + X), a softer liquid;
* ``lagged``: the density integrated in full, and the pressure taken from a copy that relaxes
  towards it by 1 / (1 + X) per substep (a lag instead of a scale);
* ``sweep-K-wO``: K Jacobi sweeps of relaxation O for the density increment d, (1 + X) d =
  v* - (w^2 dt^2 - X) d, then v^(n+1) = v* - (w dt)^2 d (the velocities the solved pressure
  gives; IISPH relaxes with 0.5).

It prints each scheme's spectral radius (above 1: the mode grows every substep) per w dt.
Nothing is timed and no solver runs: this is the linear analysis behind docs/liquid.md's
"One Jacobi sweep of the acoustic step".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fmb_tasks import cli


@dataclass
class Args:
    diagonal: float = 1.1
    """X = (c dt)^2 a_ii, the implicit system's diagonal in units of the substep."""
    w_dt: list[float] = field(default_factory=lambda: [0.3, 1.0, 1.5, 2.0, 2.5, 3.0, 3.3])
    """The modes, as w dt (w the mode's angular frequency at the equation of state's c)."""
    sweeps: list[str] = field(default_factory=lambda: ["1:1.0", "1:0.5", "2:0.5"])
    """Jacobi variants as SWEEPS:RELAXATION."""


def step_matrix(w_dt: float, diagonal: float, scheme: str) -> np.ndarray:
    """The map (v, rho) -> (v, rho) of one substep on one mode ((v, rho, rho of the pressure)
    for ``lagged``)."""
    w2 = w_dt * w_dt
    if scheme == "lagged":
        velocity = np.array([1.0, 0.0, -w2])
        integrated = velocity + np.array([0.0, 1.0, 0.0])
        seen = np.array([0.0, 0.0, 1.0])
        return np.stack([velocity, integrated, seen + (integrated - seen) / (1.0 + diagonal)])
    predicted = np.array([1.0, -w2])  # v* in terms of (v^n, rho^n)
    rho = np.array([0.0, 1.0])
    if scheme == "explicit":
        return np.stack([predicted, rho + predicted])
    if scheme == "scaled":
        return np.stack([predicted, rho + predicted / (1.0 + diagonal)])
    sweeps, relaxation = scheme.removeprefix("sweep-").split("-w")
    increment = np.zeros(2)
    for _ in range(int(sweeps)):
        jacobi = (predicted - (w2 - diagonal) * increment) / (1.0 + diagonal)
        increment = (1.0 - float(relaxation)) * increment + float(relaxation) * jacobi
    velocity = predicted - w2 * increment
    return np.stack([velocity, rho + velocity])


def spectral_radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def main(args: Args) -> None:
    if args.diagonal < 0:
        raise SystemExit(f"--diagonal must be >= 0, got {args.diagonal}")
    schemes = ["explicit", "scaled", "lagged"]
    for item in args.sweeps:
        count, sep, relaxation = item.partition(":")
        if not sep or not count.isdigit() or int(count) < 1:
            raise SystemExit(f"--sweeps items are SWEEPS:RELAXATION (e.g. 1:0.5), got {item!r}")
        schemes.append(f"sweep-{int(count)}-w{float(relaxation)}")
    print(f"spectral radius per substep, X = {args.diagonal}")
    print("| scheme | " + " | ".join(f"w dt {w:g}" for w in args.w_dt) + " |")
    print("|---" * (1 + len(args.w_dt)) + "|")
    for scheme in schemes:
        cells = " | ".join(f"{spectral_radius(step_matrix(w, args.diagonal, scheme)):.3f}"
                           for w in args.w_dt)
        print(f"| {scheme} | {cells} |")


if __name__ == "__main__":
    cli.run(main, Args)
