"""The part of a substep both pair layouts share, and the interface the host calls.

A substep follows Macklin & Mueller 2013, Algorithm 1:

1. predict x*_i from gravity and v_i, project onto the boundary, bin into the grid (lines 1-4);
2. sort into cells and rebuild the candidate lists of the envs that need it (lines 5-7);
3. neighbour lists within h, ``solver_iterations`` Jacobi iterations of lambda_i (11) and
   Delta p_i (14) with the boundary projection (lines 8-19);
4. velocity from the position change, XSPH viscosity (17), vorticity confinement (15)-(16),
   commit (lines 20-24).

Steps 1-2 are here; steps 3-4 are the layouts' (``layout_full.py``, ``layout_half.py``), which
loop over the neighbour sums differently but evaluate the same terms (``constraints.py``).
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .constraints import PBFConstraints
from .geometry import CupGeometry
from .neighbours import NeighbourGrid
from .params import SolverParams
from .particles import FROZEN, INACTIVE, ParticleFields


@ti.data_oriented
class SubstepLoops:
    """Base of the two pair layouts: prediction and neighbour search."""

    #: Loops of the shared steps run serially (the "half" layout is one serial launch).
    serial = False

    def __init__(self, prm: SolverParams, particles: ParticleFields, geometry: CupGeometry,
                 grid: NeighbourGrid, terms: PBFConstraints) -> None:
        self.prm = prm
        self.particles = particles
        self.geometry = geometry
        self.grid = grid
        self.terms = terms
        self.allocate()

    def allocate(self) -> None:
        """Create the layout's own fields (``self.prm`` and the shared parts are set)."""

    def run_step(self, pose_mats: NDArray[np.float32], n: int, dt: float,
                 out: NDArray[np.float32]) -> None:
        """Upload the cup poses (``geometry.substep_pose_matrices``), run n substeps of dt
        seconds each and reduce the results into ``out`` (``ParticleFields.reduce``)."""
        raise NotImplementedError

    @ti.func
    def predicted_position(self, i: ti.i32, st: ti.i32, e: ti.i32, s: ti.i32, dt: ti.f32):
        """Where moving particle i is binned and its pairs are found: PBF's prediction x*_i
        (Algorithm 1 lines 1-4, with the boundary projection)."""
        return self.terms.predict(i, st, e, s, dt)

    @ti.func
    def predict_and_find_neighbours(self, s: ti.i32, dt: ti.f32, inv_c):
        """Steps 1-2 of substep s (module docs)."""
        P = ti.static(self.prm.particles_per_env)
        pt = self.particles
        ti.loop_config(serialize=ti.static(self.serial))
        for i in range(self.prm.num_particles):
            st = pt.state[i]
            e = i // P
            self.grid.cell_key[i] = -1
            if st != INACTIVE:
                p = pt.pos[i]
                if st != FROZEN:
                    p = self.predicted_position(i, st, e, s, dt)
                pt.predicted[i] = p
                self.grid.bin(i, st, e, p, s, inv_c)
        self.grid.update(s, inv_c)
