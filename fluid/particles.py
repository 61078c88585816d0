"""Per-particle Taichi fields and the per-env reduction of the step's results.

All environments share one set of flat fields of size ``num_envs * P``; particle i belongs to
env ``i // P``.  World frame, SI units.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import taichi as ti

from .params import SolverParams

# Particle states (i32 field).
INACTIVE, IN_CUP, SPILLED, FROZEN = 0, 1, 2, 3

# Columns of the per-env reduction (``ParticleFields.reduce``): force on the liquid from the cup
# (3, N s), torque about the cup origin (3, N m s), max speed (m/s), particles in the cup,
# spilled (frozen included), active, spilled and not yet frozen.
REDUCE_COLUMNS = 11


@ti.data_oriented
class ParticleFields:
    """Particle state (positions x_i, velocities v_i, flags) and per-substep scratch."""

    def __init__(self, prm: SolverParams) -> None:
        self.prm = prm
        N = prm.num_particles
        self.pos = ti.Vector.field(3, ti.f32, N)  # x_i (m)
        self.vel = ti.Vector.field(3, ti.f32, N)  # v_i (m/s)
        self.state = ti.field(ti.i32, N)  # INACTIVE / IN_CUP / SPILLED / FROZEN
        self.rest_count = ti.field(ti.i32, N)  # substeps in a row a spilled particle was slow
        # x*_i, the predicted position the constraint iterations correct (m).
        self.predicted = ti.Vector.field(3, ti.f32, N)
        # x_i + dt v_i before any projection; x*_i minus this is the cup's push on i.
        self.predicted_free = ti.Vector.field(3, ti.f32, N)
        # (x*_i - x_i) / dt at the end of the iterations, before XSPH (m/s).
        self.vel_raw = ti.Vector.field(3, ti.f32, N)
        self.lam = ti.field(ti.f32, N)  # lambda_i of eq. (11) (m^2)
        self.wall_dist = ti.field(ti.f32, N)  # distance to the cavity wall (m; large if none)
        self.wall_normal = ti.Vector.field(3, ti.f32, N)  # inward cavity normal (world)
        self.omega = ti.Vector.field(3, ti.f32, N if prm.vorticity > 0 else 1)  # SPH curl, (15)
        # Integrated density (``density_mode="continuity"``): rho_i / rho_0 including the wall's
        # part, and that part Psi~(d_i) as last added (< 0: not yet, after a reset).
        n_rho = N if prm.density_mode == "continuity" else 1
        self.density = ti.field(ti.f32, n_rho)
        self.wall_psi = ti.field(ti.f32, n_rho)
        self.impulse = ti.Vector.field(3, ti.f32, N)  # impulse of the cup on each particle (N s)
        self.torque_impulse = ti.Vector.field(3, ti.f32, N)  # its moment about the cup origin

    @ti.kernel
    def reduce(self, out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """Per-env sums into the host array ``out`` (num_envs, REDUCE_COLUMNS); an ndarray
        argument saves a separate to_numpy launch per step."""
        self.reduce_body(out)

    @ti.func
    def reduce_body(self, out: ti.template()):
        P = ti.static(self.prm.particles_per_env)
        ti.loop_config(serialize=ti.static(self.prm.serial_small_loops))
        for e in range(self.prm.num_envs):
            f = ti.Vector([0.0, 0.0, 0.0])
            tq = ti.Vector([0.0, 0.0, 0.0])
            vmax = 0.0
            n_in = 0
            n_sp = 0
            n_act = 0
            n_falling = 0
            for k in range(P):
                i = e * P + k
                st = self.state[i]
                f += self.impulse[i]
                tq += self.torque_impulse[i]
                self.impulse[i] = ti.Vector([0.0, 0.0, 0.0])
                self.torque_impulse[i] = ti.Vector([0.0, 0.0, 0.0])
                if st != INACTIVE:
                    n_act += 1
                    if st == IN_CUP:
                        n_in += 1
                    else:
                        n_sp += 1
                    if st != FROZEN:
                        vmax = ti.max(vmax, self.vel[i].norm())
                    if st == SPILLED:
                        n_falling += 1
            for a in ti.static(range(3)):
                out[e, a] = f[a]
                out[e, 3 + a] = tq[a]
            out[e, 6] = vmax
            out[e, 7] = n_in
            out[e, 8] = n_sp
            out[e, 9] = n_act
            out[e, 10] = n_falling
