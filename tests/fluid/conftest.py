"""Shared fixtures for the fluid tests.

Every test reuses a few solver instances (one compile each) and calls ``reset`` to start clean,
because Taichi compiles one kernel set per solver configuration.
"""

from __future__ import annotations

import numpy as np
import pytest

import fluid

RADIUS = 0.035  # m, inner radius of the test cup
RIM = 0.10  # m, inner height
SPACING = 0.005  # m: 7 particles across the radius, coarse enough to keep the suite fast
FILL = 0.05  # m
DT = 0.01  # s, control step used by the tests


def identity_pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return np.array([[x, y, z, 1.0, 0.0, 0.0, 0.0]])


@pytest.fixture(scope="session")
def cup_sim() -> fluid.PBFFluid:
    cav = fluid.CupCavity.cylinder(radius=RADIUS, height=RIM, wall_thickness=0.003)
    return fluid.PBFFluid(cav, num_envs=1, fill_height=FILL, particle_spacing=SPACING,
                          device="cpu", cavity_offset=0.004)


@pytest.fixture(scope="session")
def settled_state(cup_sim: fluid.PBFFluid) -> dict[str, np.ndarray]:
    """State of the test cup after 0.4 s at rest (shared starting point for dynamic tests)."""
    cup_sim.reset(identity_pose())
    for _ in range(40):
        cup_sim.step(identity_pose(), DT)
    return cup_sim.state_dict()


@pytest.fixture(scope="session")
def two_cup_sim() -> fluid.PBFFluid:
    cyl = fluid.CupCavity.cylinder(radius=0.03, height=0.08)
    tapered = fluid.CupCavity.from_profile([0.025, 0.03, 0.035], [0.0, 0.04, 0.08])
    return fluid.PBFFluid([cyl, tapered], num_envs=2, fill_height=0.04, particle_spacing=0.006)
