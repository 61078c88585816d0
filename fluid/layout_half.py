"""``pair_loops="half"`` (the CPU default): a whole step in one serial launch, each pair once.

On a CPU, handing a parallel loop to Taichi's thread pool and launching a kernel from Python
each cost about as much as a whole pair pass over a few thousand particles, so one thread
without them beats several with them (``benchmarks/bench_fluid.py`` and
``benchmarks/bench_taichi_dispatch.py`` measure this).

Every particle with a candidate list is a *row* (``neighbours.py``): an env's rows are its
particles in cell order at the last list rebuild, and a row lists only the particles after it
in that order, so each pair sits in one row.  Rows run in order: a row adds each pair's term to
its own sum and the mirrored term (the sums are symmetric or antisymmetric in i, j) to the later
particle's partial sum ``partial_*[j]``.  When row i starts, every pair it does not list has
been added already, so its sum is complete at the end of its row, which consumes and zeroes
``partial_*[i]`` (a pass leaves every partial sum zero).  Frozen particles are rows that only
scatter (their own sums are dropped) and list no other frozen particle.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .particles import IN_CUP, SPILLED
from .substep import SubstepLoops


@ti.data_oriented
class HalfPairLoops(SubstepLoops):
    """Compact per-row pair lists with cached pair terms, and the scattered partial sums."""

    serial = True

    def allocate(self) -> None:
        N = self.prm.num_particles
        self.pair_capacity = N * self.prm.max_neighbours
        self.pair_start = ti.field(ti.i32, N + 1)  # pairs of row k: [pair_start[k], [k + 1])
        self.pair_j = ti.field(ti.i32, self.pair_capacity)  # the later particle of each pair
        self.pair_grad = ti.Vector.field(3, ti.f32, self.pair_capacity)  # grad_i W~_ij (8)
        self.pair_scorr = ti.field(ti.f32, self.pair_capacity)  # s_corr (13)
        # Partial sums scattered by earlier rows: density (2) and |grad|^2 (8) of the lambda
        # pass; a vector sum (grad_i C in the lambda pass, the SPH curl in the XSPH pass); and
        # a second vector sum (Delta p, the XSPH sum, eta).
        self.partial_rho = ti.field(ti.f32, N)
        self.partial_grad2 = ti.field(ti.f32, N)
        self.partial_grad = ti.Vector.field(3, ti.f32, N)
        self.partial_vec = ti.Vector.field(3, ti.f32, N)

    def run_step(self, pose_mats: NDArray[np.float32], n: int, dt: float,
                 out: NDArray[np.float32]) -> None:
        self.advance(pose_mats, n, dt, out)

    @ti.kernel
    def advance(self, poses: ti.types.ndarray(dtype=ti.f32, ndim=4), n: ti.i32, dt: ti.f32,
                out: ti.types.ndarray(dtype=ti.f32, ndim=2)):
        """A whole step in one launch, all serial: pose upload, n substeps and the reduction."""
        self.geometry.upload_poses_body(poses)
        ti.loop_config(serialize=True)
        for k in range(n):
            self.substep_body(k, dt)
        self.particles.reduce_body(out)

    @ti.func
    def substep_body(self, s: ti.i32, dt: ti.f32):
        inv_c = self.grid.inverse_cell_size()
        self.predict_and_find_neighbours(s, dt, inv_c)
        self.pair_passes(s, dt)

    @ti.func
    def is_row(self, k: ti.i32) -> ti.i32:
        P = ti.static(self.prm.particles_per_env)
        e = k // P
        return k - e * P < self.grid.num_rows[e]

    @ti.func
    def for_each_row(self, row: ti.template(), s: ti.i32, dt: ti.f32):
        """``row(k, i, s, dt)`` for every row k (particle i) in row order, on one thread: a
        pass over the pair lists (the order is what completes each row's partial sums)."""
        ti.loop_config(serialize=True)
        for k in range(self.prm.num_particles):
            if self.is_row(k):
                row(k, self.grid.row_particle[k], s, dt)

    @ti.func
    def pair_passes(self, s: ti.i32, dt: ti.f32):
        """The neighbour passes of a substep (Algorithm 1 lines 8-24), row by row."""
        self.build_pair_lists()
        for _it in range(self.prm.solver_iterations):
            self.jacobi_iteration(s, dt)
        self.for_each_row(self.velocity_row, s, dt)
        self.xsph_and_commit(s, dt)
        if ti.static(self.prm.vorticity > 0):
            self.for_each_row(self.vorticity_row, s, dt)

    @ti.func
    def build_pair_lists(self):
        """Compact pair lists: the candidates within h of each row."""
        N = ti.static(self.prm.num_particles)
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        grid = self.grid
        ti.loop_config(serialize=True)
        for _ in range(1):
            cursor = 0
            for k in range(N):
                self.pair_start[k] = cursor
                if self.is_row(k):
                    pi = pt.predicted[grid.row_particle[k]]
                    for n in range(grid.candidate_count[k]):
                        j = grid.candidate_ids[k, n]
                        dv = pi - pt.predicted[j]
                        self.pair_j[cursor] = j  # branch-free append; last slot is scratch
                        cursor = ti.min(cursor + ti.cast(dv.dot(dv) < h2, ti.i32),
                                        self.pair_capacity - 1)
            self.pair_start[N] = cursor

    @ti.func
    def jacobi_iteration(self, s: ti.i32, dt: ti.f32):
        """lambda_i (11), then Delta p_i (14) + collision response (Algorithm 1 lines 9-19).

        The lambda pass caches each pair's gradient and s_corr for the position pass, which
        therefore reads no other particle's position and can update them in place (same
        result as two buffers); so every iteration is the same code, a runtime loop compiled
        once (unrolled, the kernel takes far longer to compile)."""
        self.for_each_row(self.lambda_pass_row, s, dt)
        if ti.static(self.prm.smooth_lambda):
            self.for_each_row(self.lambda_average_row, s, dt)
        self.for_each_row(self.position_row, s, dt)

    @ti.func
    def lambda_pass_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        pt = self.particles
        lam = self.lambda_row(i, k, pt.predicted)
        st = pt.state[i]
        pt.lam[i] = lam if st == IN_CUP or st == SPILLED else 0.0

    @ti.func
    def lambda_average_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """The Shepard average of lambda around i (``lambda_smoothing="shepard"``), in place:
        the density and |grad|^2 partial sums (zero between passes) carry the earlier rows'
        weighted lambdas and weights, and no later row reads lambda_i, so row i may
        overwrite it."""
        pt = self.particles
        w0 = self.terms.poly6(0.0)
        li = pt.lam[i]
        num = self.partial_rho[i] + w0 * li
        den = self.partial_grad2[i] + w0
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dv = pt.predicted[i] - pt.predicted[j]
            r2 = dv.dot(dv)
            if r2 < ti.static(self.prm.h2):
                w = self.terms.poly6(r2)
                num += w * pt.lam[j]
                den += w
                self.partial_rho[j] += w * li
                self.partial_grad2[j] += w
        self.partial_rho[i] = 0.0
        self.partial_grad2[i] = 0.0
        st = pt.state[i]
        pt.lam[i] = num / den if st == IN_CUP or st == SPILLED else 0.0

    @ti.func
    def position_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """Delta p_i (14) from the cached pair terms, applied with the collision response."""
        pt = self.particles
        terms = self.terms
        st = pt.state[i]
        li = pt.lam[i]
        dp = self.partial_vec[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            term = terms.position_term(li, pt.lam[j], self.pair_scorr[p], self.pair_grad[p])
            dp += term
            self.partial_vec[j] -= term  # grad_j W_ji = -grad_i W_ij
        self.partial_vec[i] = ti.Vector([0.0, 0.0, 0.0])
        if st == IN_CUP or st == SPILLED:
            pt.predicted[i] = terms.apply_correction(i, st, pt.predicted[i], dp, li, s)

    @ti.func
    def velocity_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """Velocity, impulses on the cup, spill + freeze bookkeeping (Algorithm 1 line 21)."""
        pt = self.particles
        st = pt.state[i]
        if st == IN_CUP or st == SPILLED:
            self.terms.update_velocity(i, st, i // self.prm.particles_per_env,
                                       pt.predicted[i], s, dt)
        else:
            pt.vel_raw[i] = ti.Vector([0.0, 0.0, 0.0])

    @ti.func
    def xsph_and_commit(self, s: ti.i32, dt: ti.f32):
        """XSPH viscosity (17), the SPH curl (15) and x_i = x*_i (Algorithm 1 lines 22-23)."""
        self.for_each_row(self.xsph_row, s, dt)

    @ti.func
    def xsph_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        h2 = ti.static(self.prm.h2)
        pt = self.particles
        terms = self.terms
        vi = pt.vel_raw[i]
        pi = pt.predicted[i]
        acc = self.partial_vec[i]
        curl = self.partial_grad[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dv = pi - pt.predicted[j]
            r2 = dv.dot(dv)
            if r2 < h2:
                dvel = terms.xsph_term(vi, pt.vel_raw[j], terms.poly6(r2))
                acc += dvel
                self.partial_vec[j] -= dvel
                if ti.static(self.prm.vorticity > 0):
                    if r2 > 1e-14:
                        c = terms.curl_term(vi, pt.vel_raw[j], terms.spiky_grad(dv, ti.sqrt(r2)))
                        curl += c
                        self.partial_grad[j] += c  # symmetric in i, j
        self.partial_vec[i] = ti.Vector([0.0, 0.0, 0.0])
        self.partial_grad[i] = ti.Vector([0.0, 0.0, 0.0])
        terms.commit_velocity(i, pt.state[i], vi, acc, curl, pi)

    @ti.func
    def vorticity_row(self, k: ti.i32, i: ti.i32, s: ti.i32, dt: ti.f32):
        """eta = grad |omega| and the confinement velocity (16)."""
        pt = self.particles
        terms = self.terms
        st = pt.state[i]
        pi = pt.predicted[i]
        wi = pt.omega[i].norm()
        eta = self.partial_vec[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            dv = pi - pt.predicted[j]
            r2 = dv.dot(dv)
            if r2 < ti.static(self.prm.h2) and r2 > 1e-14:
                c = terms.vorticity_gradient_term(wi, pt.omega[j].norm(),
                                                  terms.spiky_grad(dv, ti.sqrt(r2)))
                eta += c
                self.partial_vec[j] += c  # both factors flip sign for j
        self.partial_vec[i] = ti.Vector([0.0, 0.0, 0.0])
        if st == IN_CUP or st == SPILLED:
            terms.confine_vorticity(i, eta, dt)

    @ti.func
    def lambda_row(self, i: ti.i32, k: ti.i32, buf: ti.template()) -> ti.f32:
        """lambda_i (11) of particle i (row k) from its partial sums and its pairs, whose
        mirrored terms it scatters and whose gradient and s_corr it caches."""
        terms = self.terms
        pi = buf[i]
        rho = terms.poly6(0.0) + self.partial_rho[i]
        grad_sum = self.partial_grad[i]
        grad2_sum = self.partial_grad2[i]
        for p in range(self.pair_start[k], self.pair_start[k + 1]):
            j = self.pair_j[p]
            w, g, scorr = terms.pair_terms(pi - buf[j])
            if ti.static(self.prm.start_gradients):
                g = terms.start_gradient(i, j)
            self.pair_grad[p] = g
            self.pair_scorr[p] = scorr
            gg = g.dot(g)
            rho += w  # eq. (2)
            grad_sum += g  # eq. (8), k = i
            grad2_sum += gg  # eq. (8), k = j
            self.partial_rho[j] += w
            self.partial_grad[j] -= g
            self.partial_grad2[j] += gg
        self.partial_rho[i] = 0.0
        self.partial_grad2[i] = 0.0
        self.partial_grad[i] = ti.Vector([0.0, 0.0, 0.0])
        return terms.lambda_from_sums(i, rho, grad_sum, grad2_sum)
