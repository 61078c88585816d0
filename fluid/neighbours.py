"""Neighbour search: uniform grid, counting sort into cells, Verlet candidate lists.

* One grid serves all envs: keys wrap modulo a small per-env block (see ``params.py``), so
  there are no hash collisions within a search and every env is sorted in the same loops.
* Candidate lists hold every same-env particle within h + skin at the last rebuild.  An env
  rebuilds its lists only when one of its particles moved more than skin / 2 since (in the world
  frame, or in the cup frame while all its liquid is in the cup); other substeps just filter
  them (Macklin & Mueller 2013, Algorithm 1 lines 5-7).
* With ``pair_loops="half"`` the lists are *rows*: an env's particles in cell order at the last
  rebuild, each listing only the particles after it in that order, so each pair is in one row.
  With ``"full"`` every particle lists all its candidates.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
from typing import Any

import numpy as np
import taichi as ti

from .geometry import CupGeometry
from .params import SolverParams
from .particles import FROZEN, IN_CUP, INACTIVE, ParticleFields


@ti.data_oriented
class NeighbourGrid:
    """Grid keys, cell-sorted particles, candidate lists and their rebuild bookkeeping."""

    def __init__(self, prm: SolverParams, particles: ParticleFields,
                 geometry: CupGeometry) -> None:
        self.prm = prm
        self.particles = particles
        self.geometry = geometry
        self.each_pair_once = prm.pair_loops == "half"
        N, E, T = prm.num_particles, prm.num_envs, prm.num_keys
        self.cell_key = ti.field(ti.i32, N)  # grid key of each particle this substep; -1: none
        self.sorted_particle = ti.field(ti.i32, N)  # particle ids in cell order
        self.sorted_pos = ti.Vector.field(3, ti.f32, N)  # their positions, same order
        self.cell_count = ti.field(ti.i32, T)
        self.cell_start = ti.field(ti.i32, T + 1)  # first sorted slot of each key
        self.cell_cursor = ti.field(ti.i32, T)
        self.block_sum = ti.field(ti.i32, prm.num_scan_blocks + 1)
        self.candidate_count = ti.field(ti.i32, N)
        self.candidate_ids = ti.field(ti.i32, (N, prm.max_candidates))
        self.built_pos_world = ti.Vector.field(3, ti.f32, N)  # position at the last rebuild
        self.built_pos_cup = ti.Vector.field(3, ti.f32, N)  # same, in the cup frame
        self.moved_world = ti.field(ti.i32, E)  # a particle moved > skin/2 in the world frame
        self.moved_cup = ti.field(ti.i32, E)  # ... in the cup frame (or one is not in the cup)
        self.force_rebuild = ti.field(ti.i32, E)
        self.rebuild = ti.field(ti.i32, E)
        self.any_rebuild = ti.field(ti.i32, ())
        # "half" rows: row k = e * P + r holds this particle; rows per env.
        self.row_particle = ti.field(ti.i32, N if self.each_pair_once else 1)
        self.num_rows = ti.field(ti.i32, E)

    # ================================================================== host
    @ti.kernel
    def mark_rebuild(self, envs: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for k in range(envs.shape[0]):
            self.force_rebuild[envs[k]] = 1

    def request_rebuild(self, envs: Any = None) -> None:
        """Rebuild the candidate lists of ``envs`` (default all) at the next substep."""
        idx = np.arange(self.prm.num_envs) if envs is None else np.asarray(envs)
        self.mark_rebuild(idx.astype(np.int32))

    # ================================================================== keys
    @ti.func
    def inverse_cell_size(self):
        return ti.Vector([1.0 / self.prm.cell_size_x, 1.0 / self.prm.cell_size_yz,
                          1.0 / self.prm.cell_size_yz])

    @ti.func
    def row_base(self, cy: ti.i32, cz: ti.i32, e: ti.i32) -> ti.i32:
        """First key of the (y, z) row of cells (cy, cz) of env e."""
        Y = ti.static(self.prm.rows_yz)
        m = Y - 1
        return ((e * Y + (cz & m)) * Y + (cy & m)) * self.prm.row_width

    @ti.func
    def key_of(self, c: ti.template(), e: ti.i32) -> ti.i32:
        # Row-contiguous keys: the (y, z, env) row picks a block of row_width slots and x
        # indexes inside it, so neighbouring x cells are neighbouring keys.
        return self.row_base(c[1], c[2], e) + (c[0] & (self.prm.row_width - 1))

    @ti.func
    def bin(self, i: ti.i32, st: ti.i32, e: ti.i32, p, s: ti.i32, inv_c):
        """Key of particle i at its predicted position p; flags its env if it moved more than
        skin / 2 since the last rebuild (world and cup frame at pose s + 1)."""
        half_skin2 = ti.static((0.5 * self.prm.skin) ** 2)
        self.cell_key[i] = self.key_of(ti.cast(ti.floor(p * inv_c), ti.i32), e)
        dw = p - self.built_pos_world[i]
        if dw.dot(dw) > half_skin2:
            self.moved_world[e] = 1  # benign race: every writer stores the same value
        if st != IN_CUP:
            self.moved_cup[e] = 1
        else:
            dl = self.geometry.to_local(p, e, s + 1) - self.built_pos_cup[i]
            if dl.dot(dl) > half_skin2:
                self.moved_cup[e] = 1

    # ================================================================== lists
    @ti.func
    def update(self, s: ti.i32, inv_c):
        """Decide which envs rebuild, sort into cells and rebuild their candidate lists."""
        self.decide_rebuilds()
        if ti.static(self.prm.is_cpu):
            self.sort_serial()
        else:
            self.sort_parallel()
        self.build_candidates(s, inv_c)

    @ti.func
    def decide_rebuilds(self):
        ti.loop_config(serialize=True)
        for _ in range(1):
            any_rb = 0
            for e in range(self.prm.num_envs):
                rb = self.force_rebuild[e] | (self.moved_world[e] & self.moved_cup[e])
                self.rebuild[e] = rb
                any_rb |= rb
                self.force_rebuild[e] = 0
                self.moved_world[e] = 0
                self.moved_cup[e] = 0
            self.any_rebuild[None] = any_rb

    @ti.func
    def sort_serial(self):
        """Counting sort on one thread: cheap at these sizes and makes neighbour order (so every
        float sum) deterministic run to run."""
        T = ti.static(self.prm.num_keys)
        ti.loop_config(serialize=True)
        for _ in range(1):
            if self.any_rebuild[None]:
                for i in range(self.prm.num_particles):
                    k = self.cell_key[i]
                    if k >= 0:
                        self.cell_count[k] += 1
                acc = 0
                for c in range(T):
                    self.cell_start[c] = acc
                    self.cell_cursor[c] = acc
                    acc += self.cell_count[c]
                    self.cell_count[c] = 0
                self.cell_start[T] = acc
                if ti.static(self.each_pair_once):
                    for e in range(self.prm.num_envs):
                        if self.rebuild[e]:
                            kpe = self.prm.keys_per_env
                            self.num_rows[e] = (self.cell_start[(e + 1) * kpe]
                                                - self.cell_start[e * kpe])
                for i in range(self.prm.num_particles):
                    k = self.cell_key[i]
                    if k >= 0:
                        c = self.cell_cursor[k]
                        self.sorted_particle[c] = i
                        self.sorted_pos[c] = self.particles.predicted[i]
                        self.cell_cursor[k] += 1

    @ti.func
    def sort_parallel(self):
        """Counting sort with atomics and a blocked prefix sum (GPU; not bit-reproducible)."""
        T = ti.static(self.prm.num_keys)
        block = ti.static(self.prm.scan_block)
        for i in range(self.prm.num_particles):
            k = self.cell_key[i]
            if k >= 0:
                ti.atomic_add(self.cell_count[k], 1)
        for b in range(self.prm.num_scan_blocks):
            acc = 0
            for c in range(b * block, ti.min((b + 1) * block, T)):
                self.cell_start[c] = acc
                acc += self.cell_count[c]
            self.block_sum[b] = acc
        ti.loop_config(serialize=True)
        for _ in range(1):
            acc = 0
            for b in range(self.prm.num_scan_blocks):
                t = self.block_sum[b]
                self.block_sum[b] = acc
                acc += t
            self.cell_start[T] = acc
        for c in range(T):
            self.cell_start[c] += self.block_sum[c // block]
            self.cell_cursor[c] = self.cell_start[c]
            self.cell_count[c] = 0
        for i in range(self.prm.num_particles):
            k = self.cell_key[i]
            if k >= 0:
                idx = ti.atomic_add(self.cell_cursor[k], 1)
                self.sorted_particle[idx] = i
                self.sorted_pos[idx] = self.particles.predicted[i]

    @ti.func
    def build_candidates(self, s: ti.i32, inv_c):
        """Candidate lists of the envs that rebuild.  Its own loop: fused with the next pass,
        LLVM compiled both into markedly slower code than the two loops apart."""
        P = ti.static(self.prm.particles_per_env)
        pt = self.particles
        ti.loop_config(serialize=ti.static(self.each_pair_once))
        for c in range(self.prm.num_particles):
            # In cell order: consecutive particles scan overlapping rows (cache friendly).
            n_act = self.cell_start[self.prm.num_keys]
            i = self.sorted_particle[ti.max(ti.min(c, n_act - 1), 0)]
            st = pt.state[i]
            e = i // P
            if c < n_act and self.rebuild[e] and st != INACTIVE:
                self.built_pos_world[i] = pt.predicted[i]
                self.built_pos_cup[i] = self.geometry.to_local(pt.predicted[i], e, s + 1)
                if ti.static(self.each_pair_once):
                    # Row k of the particle: its rank in cell order within its env.  Its list
                    # holds only particles later in that order (each pair once).
                    k = e * P + c - self.cell_start[e * self.prm.keys_per_env]
                    self.row_particle[k] = i
                    self.search(k, i, e, pt.predicted[i], inv_c, c + 1, st == FROZEN)
                elif st != FROZEN:
                    self.search(i, i, e, pt.predicted[i], inv_c, 0, False)

    @ti.func
    def search(self, row: ti.i32, i: ti.i32, e: ti.i32, pi, inv_c, first_slot: ti.i32,
               skip_frozen: ti.i32):
        """Grid search: candidate list ``row`` of i (same-env particles within h + skin in
        sorted slots >= first_slot; not frozen ones if skip_frozen)."""
        R = ti.static(self.prm.reach)
        cyz = ti.static(self.prm.cell_size_yz)
        W = ti.static(self.prm.row_width)
        cv = 0
        # Cells are R/2 wide in x and R in y, z; keys are row-contiguous in x (see key_of), so
        # each (y, z) row is one or two contiguous ranges of the sorted array.  Visiting a row
        # (hash + range look-ups) costs far more than testing a candidate, so 9 coarse rows
        # beat ~21 rows of R/2 cells; each row is cut to the x extent of the ball.
        lo = ti.cast(ti.floor((pi - R) * inv_c), ti.i32)
        hi = ti.cast(ti.floor((pi + R) * inv_c), ti.i32)
        for cy in range(lo[1], hi[1] + 1):
            gy = ti.max(0.0, ti.max(cy * cyz - pi[1], pi[1] - (cy + 1) * cyz))
            for cz in range(lo[2], hi[2] + 1):
                gz = ti.max(0.0, ti.max(cz * cyz - pi[2], pi[2] - (cz + 1) * cyz))
                g2 = gy * gy + gz * gz
                if g2 < R * R:
                    dx = ti.sqrt(R * R - g2)
                    xl = ti.cast(ti.floor((pi[0] - dx) * inv_c[0]), ti.i32)
                    xh = ti.cast(ti.floor((pi[0] + dx) * inv_c[0]), ti.i32)
                    base = self.row_base(cy, cz, e)
                    k0 = xl & (W - 1)
                    k1 = xh & (W - 1)
                    b0 = base + W
                    b1 = base
                    if k0 <= k1:
                        b0 = base + k1 + 1
                    else:
                        b1 = base + k1 + 1
                    cv = self.scan_range(row, i, pi,
                                         ti.max(self.cell_start[base + k0], first_slot),
                                         self.cell_start[b0], cv, skip_frozen)
                    cv = self.scan_range(row, i, pi, ti.max(self.cell_start[base], first_slot),
                                         self.cell_start[b1], cv, skip_frozen)
        self.candidate_count[row] = cv

    @ti.func
    def scan_range(self, row: ti.i32, i: ti.i32, pi, a: ti.i32, b: ti.i32, cv0: ti.i32,
                   skip_frozen: ti.i32) -> ti.i32:
        """Append the particles in sorted slots [a, b) within h + skin of i to its list.

        Branch-free append (the slot at the count is rewritten until a candidate is kept; the
        last slot is scratch, so a list holds at most max_candidates - 1).  The slots of a row
        hold this env's cells of that (y, z) row and x range plus cells >= 5 R away that share
        their keys, which the distance test rejects; no slot is visited twice."""
        R2 = ti.static(self.prm.reach * self.prm.reach)
        cv = cv0
        for idx in range(a, b):
            dv = pi - self.sorted_pos[idx]
            j = self.sorted_particle[idx]
            self.candidate_ids[row, cv] = j
            keep = j != i
            if ti.static(self.each_pair_once):
                keep = (skip_frozen == 0) | (self.particles.state[j] != FROZEN)
            cv = ti.min(cv + ti.cast((dv.dot(dv) < R2) & keep, ti.i32),
                        self.prm.max_candidates - 1)
        return cv
