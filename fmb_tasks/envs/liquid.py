"""Adapter between the task and the standalone ``fluid`` library.

The task owns one ``fluid.PBFFluid`` for the env's lifetime: Taichi compiles its kernels per
instance (10-20 s on this CPU), so a scene rebuild swaps the cups in with ``set_cavities``
instead of building a new solver. Capacities are sized for the largest cup any split can
draw, at the highest fill level.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

import fluid
from fmb_tasks.assets.cups import CupAsset, build_cup_asset
from fmb_tasks.splits import FILL_FRACTION_RANGE, cup_instances

GRAVITY = np.array([0.0, 0.0, -9.81])
# Low-pass time constant for the sloshing force fed back to the cup. Unfiltered, the noise of a
# per-physics-step acceleration estimate (contact jitter in the grasp, +-30 m/s^2) times the
# liquid's mass reached 7 N and made the grasp slip; 30 ms keeps the ~3-4 Hz first slosh mode.
SLOSH_FILTER_TAU = 0.03  # s


def cavity_of(asset: CupAsset) -> fluid.CupCavity:
    return fluid.CupCavity.from_profile(asset.cavity_radii, asset.cavity_heights,
                                        wall_thickness=asset.params.wall_thickness)


@lru_cache(maxsize=8)
def _capacities(spacing: float) -> tuple[int, int]:
    """Particles per env and profile points needed by the largest cup of every split."""
    particles, points = 0, 0
    for distribution in ("train", "ood"):
        for _, params in cup_instances(distribution):
            asset = build_cup_asset(params)
            cavity = cavity_of(asset)
            fill = FILL_FRACTION_RANGE[1] * float(asset.cavity_heights[-1])
            try:
                count = len(cavity.lattice_fill(fill, spacing))
            except ValueError:
                # At a coarse spacing the wall margins eat volume and this cup cannot hold the
                # highest fill; an episode with it raises at reset, so size for the rest.
                count = 0
            particles = max(particles, count)
            points = max(points, len(cavity.inner_polyline()))
    return particles, points


class CupLiquid:
    """The liquid of every sub-scene, stepped at each physics step from the cup poses."""

    def __init__(self, num_envs: int, particle_spacing: float, device: str) -> None:
        particles, points = _capacities(particle_spacing)
        largest = max((build_cup_asset(p) for d in ("train", "ood") for _, p in cup_instances(d)),
                      key=lambda a: a.cavity_volume)
        self.sim = fluid.PBFFluid(
            cavity_of(largest), num_envs=num_envs,
            fill_height=0.5 * float(largest.cavity_heights[-1]),
            particle_spacing=particle_spacing, device=device,
            cavity_offset=largest.cavity_floor_z,
            particle_capacity=particles, profile_capacity=points)
        self.num_envs = num_envs
        self._slosh = np.zeros((num_envs, 3))

    def load(self, assets: list[CupAsset], platform_boxes: np.ndarray,
             rigid_liquid_masses: list[float]) -> None:
        """New cups and platforms after a scene rebuild. ``platform_boxes``: (E, 6);
        ``rigid_liquid_masses``: the liquid mass each cup body was built to carry (kg)."""
        self.assets = assets
        self.rigid_liquid_mass = np.asarray(rigid_liquid_masses, dtype=np.float64)[:, None]
        self.sim.set_cavities([cavity_of(a) for a in assets],
                              np.array([a.cavity_floor_z for a in assets]))
        # Spilled liquid lands on the table top (z = 0) or on the platform.
        self.sim.set_obstacles(platform_boxes[:, None, :], floor_height=0.0)

    def reset(self, cup_poses: np.ndarray, env_idx: list[int], fills: np.ndarray) -> None:
        full = len(env_idx) == self.num_envs
        self._slosh[env_idx] = 0.0
        self.sim.reset(cup_poses, env_idx=None if full else env_idx, fill_height=fills)

    def step(self, cup_poses: np.ndarray, dt: float) -> None:
        self.sim.step(cup_poses, dt)

    def sloshing_force(self, cup_acceleration: np.ndarray, dt: float) -> np.ndarray:
        """Force (E, 3) of the liquid on the cup beyond what the rigid model already applies.

        The cup body carries the liquid's mass, so PhysX applies the weight and the inertia of
        a liquid moving rigidly with the cup, -m (a - g). Only the remainder, the sloshing, is
        applied as an external force. The liquid's torque is not applied yet.
        """
        # The rigid body keeps the mass it was built with, spilled or not; subtract exactly what
        # PhysX applies for it.
        raw = self.sim.cup_wrench()[:, :3] + self.rigid_liquid_mass * (cup_acceleration - GRAVITY)
        self._slosh += dt / (SLOSH_FILTER_TAU + dt) * (raw - self._slosh)
        return self._slosh.copy()

    def spilled_fraction(self) -> np.ndarray:
        return self.sim.spilled_fraction()

    def positions(self) -> np.ndarray:
        return self.sim.positions()

    def state_dict(self) -> dict[str, np.ndarray]:
        return self.sim.state_dict()

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        self.sim.load_state_dict(state)
