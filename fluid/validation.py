"""Checks of a liquid against linear sloshing theory, through the solvers' public API.

An upright cylinder of inner radius R filled to depth d:

* **first slosh mode** (``first_mode_hz``): w^2 = g k tanh(k d), k = 1.8412 / R, the first
  antisymmetric mode of an upright cylinder.  ``free_decay`` moves the cup sideways (half
  cosine) and stops it; a damped cosine fitted to the liquid's centre of mass relative to the
  cup gives the frequency and the damping ratio zeta.  Water in a cup this size has zeta of
  about 0.01.
* **viscous damping of that mode** (``viscous_damping_ratio``): the potential-flow mode's
  bulk dissipation 2 mu integral e_ij e_ij dV over twice its kinetic energy, with free-slip
  walls (no boundary layer), as the laminar viscosity term sees them.  In deep water it is
  Lamb's amplitude decay rate 2 nu k^2; the side wall's curvature takes 6% off that here.
* **viscous decay of a swirl** (``swirl_decay``): v_theta = Omega r cos(pi z / d) meets a
  free-slip floor and side wall and a stress-free surface, so it is an exact mode of the
  viscous equations (to first order in Omega) that decays at nu (pi / d)^2; its dissipation
  fills the depth instead of the kernel-deep surface layer the slosh mode's lies in.
* **steady-acceleration surface** (``steady_tilt``): under a constant horizontal acceleration
  a the free surface tilts by atan(a / g).  The slope is that of volume-based column heights
  (particles per slab over the slab's chord), averaged over a steady window.

Used by ``benchmarks/fluid_fidelity.py`` and the theory tests; nothing here is timed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .cavity import CupCavity
from .solver import LiquidSolver

GRAVITY = 9.81  # m/s^2
# s, the step the checks give the liquid: its host's physics step (FMB-CupTransport-v1 steps
# its liquid once per 100 Hz physics step), so they measure the substeps the env runs.
HOST_DT = 0.01
# Short names of ``fluid.Liquid`` arguments in ``solver_options``.
OPTION_ALIASES = {"substep": "max_substep_dt", "xsph": "xsph_viscosity",
                  "iterations": "solver_iterations", "density": "density_mode",
                  "delta": "density_diffusion", "gradients": "constraint_gradients"}
_INTEGER_OPTIONS = ("solver_iterations",)
_TEXT_OPTIONS = ("scheme", "density_mode", "pair_loops", "constraint_gradients",
                 "lambda_smoothing", "density_resync")


def solver_options(text: str) -> dict[str, Any]:
    """``fluid.Liquid`` keyword arguments (``scheme`` and config fields) from ``base`` (none)
    or ``key=value[,key=value]``, with the short names of ``OPTION_ALIASES`` (e.g.
    ``scheme=wcsph,density=continuity``)."""
    options: dict[str, Any] = {}
    if text == "base":
        return options
    for item in text.split(","):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"solver variant {text!r}: each item must be KEY=VALUE (or 'base')")
        key = OPTION_ALIASES.get(key, key)
        options[key] = (value if key in _TEXT_OPTIONS else int(value)
                        if key in _INTEGER_OPTIONS else float(value))
    return options


def first_mode_hz(radius: float, depth: float) -> float:
    """Linear theory's first antisymmetric slosh frequency (Hz) of an upright cylinder."""
    k = 1.8412 / radius
    return math.sqrt(GRAVITY * k * math.tanh(k * depth)) / (2 * math.pi)


def viscous_damping_ratio(radius: float, depth: float, viscosity: float) -> float:
    """Damping ratio that a kinematic ``viscosity`` (m^2/s) adds to the first slosh mode of
    an upright cylinder with free-slip walls: gamma / w, gamma = <D> / (2 E).

    The mode phi = J1(k r) cos(theta) cosh(k (z + d)) is a potential flow, so its
    dissipation 2 mu integral e_ij e_ij dV equals mu times the surface integral of
    d|u|^2/dn: over the free surface, and negative over the side wall r = R (where
    J1'(k R) = 0); the bottom gives nothing.  Its energy is twice the kinetic energy, the
    free-surface integral of phi d(phi)/dz / 2."""
    from scipy.integrate import quad
    from scipy.special import j1, jvp

    k = 1.8412 / radius
    omega = 2.0 * math.pi * first_mode_hz(radius, depth)
    cosh_d, sinh_d = math.cosh(k * depth), math.sinh(k * depth)

    def surface_term(r: float) -> float:  # theta integrals of cos^2 and sin^2 are both pi
        bessel, slope = float(j1(k * r)), float(jvp(1, k * r))
        hoop = (bessel / r) ** 2 if r > 0 else (0.5 * k) ** 2
        return 2 * k * cosh_d * sinh_d * math.pi * (k**2 * (slope**2 + bessel**2) + hoop) * r

    free_surface = quad(surface_term, 0.0, radius)[0]
    side = -2.0 * float(j1(k * radius)) ** 2 / radius**2 * math.pi * quad(
        lambda z: math.cosh(k * (z + depth)) ** 2, -depth, 0.0)[0]
    kinetic = 0.5 * quad(lambda r: float(j1(k * r)) ** 2 * math.pi * cosh_d * k * sinh_d * r,
                         0.0, radius)[0]
    # Peak dissipation / (4 x peak kinetic energy) = <D> / (2 E) for a standing wave.
    return viscosity * (free_surface + side) / (4.0 * kinetic) / omega


def swirl_decay(sim: LiquidSolver, radius: float, swirl: float = 2.0, seconds: float = 0.4,
                dt: float = HOST_DT) -> float:
    """Decay rate (1/s) of the swirl v_theta = ``swirl`` r cos(pi z / d) (z above the floor,
    d the liquid's depth) started in env 0's settled liquid (cup at the origin, upright): the
    slope of log A(t), A the velocities' projection on the mode, while A is over a tenth of
    its start.  Viscous theory:
    nu (pi / d)^2 (``viscous_swirl_rate``).  The solver's state is restored afterwards."""
    saved = sim.state_dict()
    active = saved["active"][0]
    x = saved["positions"][0].astype(np.float64)
    floor = float(np.nanmin(x[active, 2])) - 0.5 * sim.spacing  # centres keep s/2 off it
    k = math.pi / depth(sim, radius)

    def mode_amplitude(positions: NDArray, velocities: NDArray) -> float:
        p, v = positions[active].astype(np.float64), velocities[active].astype(np.float64)
        shape = np.cos(k * (p[:, 2] - floor))
        v_theta = p[:, 0] * v[:, 1] - p[:, 1] * v[:, 0]  # r v_theta
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        return float(np.sum(v_theta * shape) / np.sum(r2 * shape**2))

    state = {key: value.copy() for key, value in saved.items()}
    shape = np.cos(k * (x[:, 2] - floor))[:, None]
    state["velocities"][0] = (swirl * shape * np.stack(
        [-x[:, 1], x[:, 0], np.zeros(len(x))], axis=1)).astype(np.float32)
    sim.load_state_dict(state)
    rest = _pose()
    times, amplitudes = [], []
    for step in range(int(round(seconds / dt)) + 1):
        if step:
            sim.step(rest, dt)
        current = sim.state_dict()
        times.append(step * dt)
        amplitudes.append(mode_amplitude(current["positions"][0], current["velocities"][0]))
    sim.load_state_dict(saved)
    amplitudes = np.asarray(amplitudes)
    # Fit while the swirl stands out of the liquid's jitter: down to a tenth of its start.
    kept = np.cumprod(amplitudes > 0.1 * amplitudes[0]).astype(bool)
    if kept.sum() < 4:
        raise RuntimeError(f"the swirl fell under a tenth of its start within "
                           f"{kept.sum() * dt:.3f} s: use a shorter dt or a stronger swirl")
    return float(-np.polyfit(np.asarray(times)[kept], np.log(amplitudes[kept]), 1)[0])


def viscous_swirl_rate(viscosity: float, liquid_depth: float) -> float:
    """Viscous theory's decay rate (1/s) of ``swirl_decay``'s mode: nu (pi / d)^2."""
    return viscosity * (math.pi / liquid_depth) ** 2


def surface_tilt_deg(acceleration: float) -> float:
    """Equilibrium free-surface tilt (deg) under a steady horizontal acceleration (m/s^2)."""
    return math.degrees(math.atan(acceleration / GRAVITY))


def _pose(x: float = 0.0) -> NDArray[np.float64]:
    return np.array([[x, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])


def settle(sim: LiquidSolver, seconds: float, dt: float = HOST_DT,
           fill_height: float | None = None) -> None:
    """Refill env 0 (to ``fill_height``, default the solver's) with its cup upright at the
    origin and let the liquid come to rest for ``seconds``: the start of every check here."""
    rest = _pose()
    sim.reset(rest, fill_height=fill_height)
    for _ in range(int(round(seconds / dt))):
        sim.step(rest, dt)


def depth(sim: LiquidSolver, radius: float) -> float:
    """Liquid depth (m) of env 0 from its particle count, as if at rest in a cylinder."""
    return float(sim.num_active()[0]) * sim.spacing**3 / (math.pi * radius**2)


@dataclass(frozen=True)
class Decay:
    frequency_hz: float
    theory_hz: float
    damping_ratio: float
    fit_rms_over_amplitude: float  # how well one damped cosine explains the motion
    spilled_fraction: float

    @property
    def clean(self) -> bool:
        """Whether this was a damped oscillation at all: no liquid left the cup and one damped
        cosine explains the centre of mass (an unstable setting boils over or drifts, and a
        fit to that returns numbers that mean nothing)."""
        return (self.spilled_fraction < 1e-3 and self.fit_rms_over_amplitude < 0.2
                and self.damping_ratio > 0)


def free_decay(sim: LiquidSolver, radius: float, amplitude: float = 0.005,
               seconds: float = 2.0, dt: float = HOST_DT) -> Decay:
    """Ring-down of the first mode of env 0 (cup at the origin, upright, settled): the cup
    moves ``amplitude`` metres along x over 0.1 s (half cosine) and stops.  The solver's state
    is restored afterwards."""
    from scipy.optimize import curve_fit

    state = sim.state_dict()
    t_move = 0.1
    times, com = [], []
    for k in range(int((t_move + seconds) / dt)):
        t = (k + 1) * dt
        x_cup = amplitude * 0.5 * (1 - math.cos(math.pi * min(t / t_move, 1.0)))
        sim.step(_pose(x_cup), dt)
        x = sim.positions()[0]
        x = x[np.isfinite(x[:, 0])]
        times.append(t)
        com.append(float(x[:, 0].mean()) - x_cup)
    spilled = float(sim.spilled_fraction()[0])
    theory = first_mode_hz(radius, depth(sim, radius))
    sim.load_state_dict(state)
    t, y = np.array(times), np.array(com)
    keep = t > t_move + 0.02
    t, y = t[keep] - t[keep][0], y[keep]

    def ring(t: NDArray, a: float, decay: float, omega: float, phase: float,
             offset: float) -> NDArray:
        return a * np.exp(-decay * t) * np.cos(omega * t + phase) + offset

    guess = [float(np.abs(y - y.mean()).max()), 1.0, 2 * math.pi * theory, 0.0,
             float(y.mean())]
    params, _ = curve_fit(ring, t, y, p0=guess, maxfev=20000)
    a, decay, omega_d, _, _ = params
    omega_n = math.hypot(omega_d, decay)
    rms = float(np.sqrt(np.mean((ring(t, *params) - y) ** 2)) / max(abs(a), 1e-12))
    return Decay(frequency_hz=abs(omega_d) / (2 * math.pi), theory_hz=theory,
                 damping_ratio=decay / omega_n, fit_rms_over_amplitude=rms,
                 spilled_fraction=spilled)


def column_slope(x_local: NDArray, radius: float, spacing: float,
                 volumes: NDArray | None = None) -> float:
    """Slope dz/dx of the free surface from particle positions in the cup frame: the height
    of each slab along x is its liquid volume over its area, with each particle's volume
    m_i / rho_i (``volumes``, m^3; None: the rest volume s^3 each).  Counting particles
    overstates a compressible liquid's slope by 1 + g H / c^2 (depth H, sound speed c): the
    deeper column holds more mass per height."""
    if volumes is None:
        volumes = np.full(len(x_local), spacing**3)
    edges = np.arange(-radius + spacing, radius - spacing + 1e-9, spacing)
    centres, heights = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (x_local[:, 0] >= lo) & (x_local[:, 0] < hi)
        c = 0.5 * (lo + hi)
        centres.append(c)
        heights.append(volumes[inside].sum() / (spacing * 2.0 * math.sqrt(radius**2 - c**2)))
    return float(np.polyfit(centres, heights, 1)[0])


def surface_slope(sim: LiquidSolver, radius: float, x_cup: float = 0.0) -> float:
    """:func:`column_slope` of env 0's active particles in an upright cylinder of ``radius``
    whose axis is at x = ``x_cup`` (world), with the solver's particle volumes."""
    x, volumes = sim.positions()[0], sim.particle_volumes()[0]
    active = np.isfinite(x[:, 0])
    x = x[active]
    x[:, 0] -= x_cup
    return column_slope(x, radius, sim.spacing, volumes[active])


def steady_tilt(sim: LiquidSolver, radius: float, acceleration: float = 2.0,
                dt: float = HOST_DT) -> tuple[float, float]:
    """(surface tilt in degrees, mean x force of the liquid on the cup in N) of env 0 under a
    horizontal acceleration ramped in over 0.3 s, averaged over 0.9-1.5 s.  The solver's
    state is restored afterwards."""
    state = sim.state_dict()
    a, ramp = acceleration, 0.3

    def position(t: float) -> float:
        if t < ramp:
            return a * t**3 / (6 * ramp)
        return a * ramp**2 / 6 + a * ramp / 2 * (t - ramp) + 0.5 * a * (t - ramp) ** 2

    slopes, forces = [], []
    for k in range(int(1.5 / dt)):
        t = (k + 1) * dt
        x_cup = position(t)
        sim.step(_pose(x_cup), dt)
        if t > 0.9:
            slopes.append(surface_slope(sim, radius, x_cup))
            forces.append(float(sim.cup_wrench()[0, 0]))
    sim.load_state_dict(state)
    return math.degrees(math.atan(-float(np.mean(slopes)))), float(np.mean(forces))


def steady_tilts(sim: LiquidSolver, radius: float, acceleration: float = 2.0,
                 dt: float = HOST_DT, fills: int = 4, settle_seconds: float = 0.5,
                 fill_height: float | None = None) -> list[tuple[float, float]]:
    """``steady_tilt``'s (tilt in deg, x force in N) on ``fills`` fills: env 0 as it stands
    (settled), then refilled and settled ``settle_seconds`` plus 0.05 s more each time.  One
    reading of a lightly damped liquid spreads by about a degree in a 2.5 cm cup (its first
    mode still rings in the 0.6 s window), so a 1 deg check needs the mean of several."""
    if fills < 1:
        raise ValueError(f"fills must be >= 1, got {fills}")
    tilts = []
    for n in range(fills):
        if n > 0:
            settle(sim, settle_seconds + 0.05 * n, dt, fill_height=fill_height)
        tilts.append(steady_tilt(sim, radius, acceleration, dt))
    return tilts


# ------------------------------------------------------------------ static tilt and spill
def _segment_area(radius: NDArray, bound: NDArray) -> NDArray:
    """Area of the part x <= bound of discs of the given radii (vectorised)."""
    a = np.clip(bound / np.maximum(radius, 1e-12), -1.0, 1.0)
    cut = radius**2 * np.arccos(a) - a * radius * radius * np.sqrt(1.0 - a * a)
    return np.pi * radius**2 - cut


def retained_volume(cavity: CupCavity, tilt_rad: float, slices: int = 4000,
                    head: float = 0.0) -> float:
    """Most liquid (m^3) the cavity holds at rest when tilted by ``tilt_rad``: the part below
    the level plane through the rim's lowest point (integrated slice by slice over z), or
    ``head`` metres above it (a surface held above the lip; the cavity ends at the rim)."""
    z = (np.arange(slices) + 0.5) * cavity.rim_height / slices
    dz = cavity.rim_height / slices
    s, c = math.sin(tilt_rad), math.cos(tilt_rad)
    if s < 1e-12:
        return cavity.volume_below(cavity.rim_height)
    # The cavity is symmetric, so take the tilt that makes cup-frame up (s, 0, c): the lowest
    # rim point is at x = -R_rim, level c H - s R_rim, and in the slice at height z the liquid
    # fills x s + z c <= c H - s R_rim.
    level = c * cavity.rim_height - s * cavity.rim_radius + head
    bound = (level - z * c) / s
    return float(np.sum(_segment_area(cavity.radius_at(z), bound)) * dz)


def spill_fraction_expected(cavity: CupCavity, fill: float, tilt_rad: float,
                            head: float = 0.0) -> float:
    """Fraction of a fill (m above the floor) that runs out when the cup is tilted statically
    by ``tilt_rad`` and the liquid comes to rest, its surface ``head`` metres above the rim's
    lowest point (0: geometry)."""
    volume = cavity.volume_below(fill)
    return max(0.0, 1.0 - retained_volume(cavity, tilt_rad, head=head) / volume)


def spill_onset_deg(cavity: CupCavity, fill: float) -> float:
    """Smallest static tilt (deg) at which the equilibrium surface reaches the rim; for a
    cylinder of radius R, rim H and fill h (surface clear of the floor), atan((H - h) / R)."""
    volume = cavity.volume_below(fill)
    lo, hi = 0.0, math.pi / 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if retained_volume(cavity, mid) >= volume else (lo, mid)
    return math.degrees(lo)


def static_tilt_spill(sim: LiquidSolver, tilt_deg: float, ramp_seconds: float = 1.5,
                      hold_seconds: float = 1.5, dt: float = HOST_DT) -> float:
    """Spilled fraction of env 0 after its cup (upright at the origin, settled) is tilted
    about y by ``tilt_deg`` along a smooth ramp and held there."""
    steps = int((ramp_seconds + hold_seconds) / dt)
    for k in range(steps):
        t = (k + 1) * dt
        u = min(t / ramp_seconds, 1.0)
        angle = math.radians(tilt_deg) * (u * u * (3.0 - 2.0 * u))  # smoothstep
        pose = np.array([[0.0, 0.0, 0.0, math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0]])
        sim.step(pose, dt)
    return float(sim.spilled_fraction()[0])
