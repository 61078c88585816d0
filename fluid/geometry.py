"""Cup, obstacle and cup-pose data on the device, and the boundary projections.

Simulation happens in the world frame.  A cup boundary is evaluated by transforming a particle
into the cup frame with the cup pose interpolated at the end of the substep, so no fictitious
forces are needed and a moving wall simply pushes particles (position based collision response,
Macklin & Mueller 2013, Algorithm 1 line 14).

* Liquid in the cup is kept ``margin`` inside the *cavity*: exact signed distance to the revolved
  inner polyline (r, z), open at the top.
* Spilled liquid collides with the *outside* of the cup (the solid wall + base polygon), the
  floor plane and axis-aligned obstacle boxes (the platform), with friction.

Poses follow SAPIEN: (x, y, z, qw, qx, qy, qz), world frame; the cup body origin is at its outer
bottom and the cavity frame sits ``cavity_offset`` above it along the cup axis.
"""

# No ``from __future__ import annotations``: Taichi reads kernel and function annotations.
import math
from collections.abc import Sequence

import numpy as np
import taichi as ti
from numpy.typing import NDArray

from .cavity import CupCavity
from .params import SolverParams
from .particles import IN_CUP
from .pose import quat_to_matrix, slerp


def profile_capacities(cavities: Sequence[CupCavity], profile_capacity: int) -> tuple[int, int]:
    """Points to reserve per env for the inner and the solid polyline (``profile_capacity``
    reserves room for cups swapped in later by ``set_cavities``)."""
    n_inner = max([int(profile_capacity)] + [len(c.inner_polyline()) for c in cavities])
    n_solid = max([2 * int(profile_capacity) + 2]
                  + [len(c.solid_polyline(1.0)) for c in cavities])
    return n_inner, n_solid


def base_thickness(cavities: Sequence[CupCavity], offsets: NDArray[np.float64]
                   ) -> NDArray[np.float64]:
    """Base thickness per env (m): the cavity offset, or the wall thickness if that is <= 0."""
    return np.where(offsets > 0, offsets, np.array([c.wall_thickness for c in cavities]))


def cup_reach(cavities: Sequence[CupCavity], offsets: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (m) from the cup body origin to the farthest point of each cup: bounds the wall
    speed that a rotation causes."""
    return np.array([
        math.hypot(c.max_radius + c.wall_thickness, abs(off) + c.rim_height)
        for c, off in zip(cavities, offsets)
    ])


def substep_pose_matrices(prev: NDArray[np.float64], poses: NDArray[np.float64], n: int,
                          max_substeps: int) -> NDArray[np.float32]:
    """[R | origin] (max_substeps + 1, E, 3, 4) of the cup poses at the substep boundaries k / n
    of a step from ``prev`` to ``poses`` (E, 7): position interpolated linearly, orientation
    by slerp; slots past n repeat the final pose."""
    E = len(poses)
    alphas = np.arange(n + 1) / n
    rots = np.zeros((max_substeps + 1, E, 3, 3), np.float32)
    orig = np.zeros((max_substeps + 1, E, 3), np.float32)
    for k, a in enumerate(alphas):
        q = slerp(prev[:, 3:], poses[:, 3:], a)
        rots[k] = quat_to_matrix(q)
        orig[k] = (1.0 - a) * prev[:, :3] + a * poses[:, :3]
    rots[n + 1:] = rots[n]
    orig[n + 1:] = orig[n]
    return np.ascontiguousarray(np.concatenate([rots, orig[..., None]], axis=-1))


@ti.data_oriented
class CupGeometry:
    """Per-env cup profiles, obstacles and cup poses (fields), and the projections onto them."""

    def __init__(self, prm: SolverParams, inner_capacity: int, solid_capacity: int) -> None:
        self.prm = prm
        E = prm.num_envs
        # Cup pose per substep boundary: [R | origin] (3 x 4), one upload per step.
        self.cup_pose = ti.Matrix.field(3, 4, ti.f32, (prm.max_substeps + 1, E))
        self.cavity_offset = ti.field(ti.f32, E)  # inner floor z in the cup body frame (m)
        self.rim_height = ti.field(ti.f32, E)  # m above the inner floor
        self.rim_radius = ti.field(ti.f32, E)  # m
        self.inner_count = ti.field(ti.i32, E)  # points of the inner polyline
        self.solid_count = ti.field(ti.i32, E)  # points of the solid (wall + base) polyline
        self.inner_profile = ti.Vector.field(2, ti.f32, (E, inner_capacity))  # (r, z) points
        self.solid_profile = ti.Vector.field(2, ti.f32, (E, solid_capacity))  # (r, z) points
        self.floor_height = ti.field(ti.f32, E)  # world z of the floor plane (m)
        self.num_boxes = ti.field(ti.i32, E)
        self.box_center = ti.Vector.field(3, ti.f32, (E, prm.max_boxes))  # world (m)
        self.box_half = ti.Vector.field(3, ti.f32, (E, prm.max_boxes))  # half extents (m)

    # ================================================================== uploads (host)
    def upload_cavities(self, cavities: Sequence[CupCavity], offsets: NDArray[np.float64],
                        base: NDArray[np.float64]) -> None:
        """One cup per env: inner and solid polylines, rim, cavity offsets (m)."""
        E = self.prm.num_envs
        n_inner, n_solid = self.inner_profile.shape[1], self.solid_profile.shape[1]
        inner = np.zeros((E, n_inner, 2), np.float32)
        solid = np.zeros((E, n_solid, 2), np.float32)
        inner_count = np.zeros(E, np.int32)
        solid_count = np.zeros(E, np.int32)
        for e, c in enumerate(cavities):
            a, b = c.inner_polyline(), c.solid_polyline(float(base[e]))
            if len(a) > n_inner or len(b) > n_solid:
                raise ValueError(f"cavity {e} has {len(a)}/{len(b)} profile points, more than "
                                 f"the {n_inner}/{n_solid} reserved (raise profile_capacity)")
            inner[e, : len(a)] = a
            solid[e, : len(b)] = b
            inner_count[e], solid_count[e] = len(a), len(b)
        self.cavity_offset.from_numpy(offsets.astype(np.float32))
        self.rim_height.from_numpy(np.array([c.rim_height for c in cavities], np.float32))
        self.rim_radius.from_numpy(np.array([c.rim_radius for c in cavities], np.float32))
        self.inner_count.from_numpy(inner_count)
        self.solid_count.from_numpy(solid_count)
        self.inner_profile.from_numpy(inner)
        self.solid_profile.from_numpy(solid)

    def upload_obstacles(self, boxes: NDArray[np.float64], floor: NDArray[np.float64]) -> None:
        """World axis-aligned boxes (E, K, 6): centre xyz + half extents xyz (m), K <= max_boxes,
        and the floor height per env (m)."""
        E, K = self.prm.num_envs, self.prm.max_boxes
        centre = np.zeros((E, K, 3), np.float32)
        half = np.zeros((E, K, 3), np.float32)
        centre[:, : boxes.shape[1]] = boxes[:, :, :3]
        half[:, : boxes.shape[1]] = boxes[:, :, 3:]
        self.box_center.from_numpy(centre)
        self.box_half.from_numpy(half)
        self.num_boxes.from_numpy(np.full(E, boxes.shape[1], np.int32))
        self.floor_height.from_numpy(floor.astype(np.float32))

    @ti.kernel
    def upload_poses(self, poses: ti.types.ndarray(dtype=ti.f32, ndim=4)):
        """Cup poses of one step, see :func:`substep_pose_matrices`."""
        self.upload_poses_body(poses)

    @ti.func
    def upload_poses_body(self, poses: ti.template()):
        # On CPU, handing a parallel loop to Taichi's thread pool costs more than this loop's
        # work for a few envs: it runs serially on the calling thread then.
        ti.loop_config(serialize=ti.static(self.prm.serial_small_loops))
        for s, e in ti.ndrange(poses.shape[0], poses.shape[1]):
            m = ti.Matrix.zero(ti.f32, 3, 4)
            for a, b in ti.static(ti.ndrange(3, 4)):
                m[a, b] = poses[s, e, a, b]
            self.cup_pose[s, e] = m

    # ================================================================== frames
    @ti.func
    def rotation(self, s: ti.i32, e: ti.i32):
        """Cup orientation R (cup to world) of env e at substep boundary s."""
        m = self.cup_pose[s, e]
        return ti.Matrix([[m[0, 0], m[0, 1], m[0, 2]], [m[1, 0], m[1, 1], m[1, 2]],
                          [m[2, 0], m[2, 1], m[2, 2]]])

    @ti.func
    def origin(self, s: ti.i32, e: ti.i32):
        """Cup body origin (world, m) of env e at substep boundary s."""
        m = self.cup_pose[s, e]
        return ti.Vector([m[0, 3], m[1, 3], m[2, 3]])

    @ti.func
    def to_local(self, p, e: ti.i32, s: ti.i32):
        """World point -> cavity frame (origin on the inner floor)."""
        q = self.rotation(s, e).transpose() @ (p - self.origin(s, e))
        q[2] -= self.cavity_offset[e]
        return q

    @ti.func
    def from_local(self, q, e: ti.i32, s: ti.i32):
        """Cavity frame point -> world."""
        ql = q
        ql[2] += self.cavity_offset[e]
        return self.rotation(s, e) @ ql + self.origin(s, e)

    @ti.func
    def radial(self, q):
        """Radius of a cavity-frame point and its radial unit vector (x, y)."""
        r = ti.sqrt(q[0] * q[0] + q[1] * q[1])
        er = ti.Vector([1.0, 0.0])
        if r > 1e-9:
            er = ti.Vector([q[0] / r, q[1] / r])
        return r, er

    # ================================================================== projections
    @ti.func
    def inner_segment_closest(self, qq, e: ti.i32, k: ti.i32):
        """Squared distance, closest point and unit normal of inner profile segment k."""
        a = self.inner_profile[e, k]
        b = self.inner_profile[e, k + 1]
        ab = b - a
        t = ti.min(ti.max((qq - a).dot(ab) / ab.dot(ab), 0.0), 1.0)
        c = a + t * ab
        return (qq - c).dot(qq - c), c, ti.Vector([-ab[1], ab[0]]).normalized()

    @ti.func
    def project_cavity(self, p, e: ti.i32, s: ti.i32):
        """Keep an in-cup particle >= margin inside the open cavity.

        Returns (new world position, distance to the cavity wall, inward world normal)."""
        q = self.to_local(p, e, s)
        r, er = self.radial(q)
        z = q[2]
        qq = ti.Vector([r, z])
        nv = self.inner_count[e]
        # Wall segments k = 1 .. nv-2 rise strictly in z (segment 0 is the floor).  Start at
        # the one spanning z (binary search) and walk down/up only while a segment's z range
        # is nearer than the best distance so far: a few segments instead of the whole profile.
        lo = 1
        hi = nv - 2
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.inner_profile[e, mid][1] <= z:
                lo = mid
            else:
                hi = mid - 1
        kc = lo
        best, cbest, nseg = self.inner_segment_closest(qq, e, 0)
        d2, c, nk = self.inner_segment_closest(qq, e, kc)
        if d2 < best:
            best, cbest, nseg = d2, c, nk
        k = kc - 1
        while k >= 1:
            gap = z - self.inner_profile[e, k + 1][1]
            if gap > 0.0 and gap * gap >= best:
                break
            d2, c, nk = self.inner_segment_closest(qq, e, k)
            if d2 < best:
                best, cbest, nseg = d2, c, nk
            k -= 1
        k = kc + 1
        while k <= nv - 2:
            gap = self.inner_profile[e, k][1] - z
            if gap > 0.0 and gap * gap >= best:
                break
            d2, c, nk = self.inner_segment_closest(qq, e, k)
            if d2 < best:
                best, cbest, nseg = d2, c, nk
            k += 1
        rf = self.rim_radius[e]  # above the rim
        a = self.inner_profile[e, kc]
        b = self.inner_profile[e, kc + 1]
        if z < self.inner_profile[e, 1][1]:
            rf = self.inner_profile[e, 1][0]
        elif z <= b[1]:
            rf = a[0] + (z - a[1]) / (b[1] - a[1]) * (b[0] - a[0])
        dist = ti.sqrt(best)
        inside = z >= 0.0 and r <= rf
        n_in = nseg
        if dist > 1e-7:
            n_in = (qq - cbest) / dist
            if not inside:
                n_in = -n_in
        d_signed = dist if inside else -dist
        pn = p
        # Above the rim and outside its radius (or far above it) the particle is leaving the
        # cup: leave it free, it is flagged spilled at the end of the substep.  Pulling it back
        # to the lip would be a large, non-physical jump (and a velocity spike).
        leaving = z > self.rim_height[e] and (
            r > self.rim_radius[e] or z > self.rim_height[e] + self.rim_radius[e])
        if d_signed < self.prm.margin and not leaving:
            qn = qq + (self.prm.margin - d_signed) * n_in
            ql = ti.Vector([qn[0] * er[0], qn[0] * er[1], qn[1]])
            pn = self.from_local(ql, e, s)
            d_signed = self.prm.margin
        nw = self.rotation(s, e) @ ti.Vector([n_in[0] * er[0], n_in[0] * er[1], n_in[1]])
        return pn, d_signed, nw

    @ti.func
    def project_outside(self, p, x_prev, e: ti.i32, s: ti.i32):
        """Spilled particle: push out of the cup solid, floor plane and obstacle boxes; on
        floor and box contacts keep (1 - friction) of the tangential move from x_prev."""
        margin = ti.static(self.prm.margin)
        keep = ti.static(1.0 - self.prm.friction)
        q = self.to_local(p, e, s)
        r, er = self.radial(q)
        qq = ti.Vector([r, q[2]])
        best = 1e30
        cbest = ti.Vector([0.0, 0.0])
        nseg = ti.Vector([0.0, 1.0])
        crossings = 0
        nv = self.solid_count[e]
        for k in range(nv - 1):
            a = self.solid_profile[e, k]
            b = self.solid_profile[e, k + 1]
            ab = b - a
            t = ti.min(ti.max((qq - a).dot(ab) / ab.dot(ab), 0.0), 1.0)
            c = a + t * ab
            d2 = (qq - c).dot(qq - c)
            if d2 < best:
                best = d2
                cbest = c
                nseg = ti.Vector([-ab[1], ab[0]]).normalized()
            if (a[1] > qq[1]) != (b[1] > qq[1]):  # even-odd inside test, ray towards +r
                rc = a[0] + (qq[1] - a[1]) * ab[0] / ab[1]
                if qq[0] < rc:
                    crossings += 1
        pn = p
        dist = ti.sqrt(best)
        inside = (crossings % 2) == 1
        d_signed = -dist if inside else dist
        if d_signed < margin:
            n_out = nseg
            if dist > 1e-7:
                n_out = (qq - cbest) / dist
                if inside:
                    n_out = -n_out
            qn = qq + (margin - d_signed) * n_out
            ql = ti.Vector([qn[0] * er[0], qn[0] * er[1], qn[1]])
            pn = self.from_local(ql, e, s)
        # floor plane
        fz = self.floor_height[e] + margin
        if pn[2] < fz:
            pn[2] = fz
            pn[0] = x_prev[0] + (pn[0] - x_prev[0]) * keep
            pn[1] = x_prev[1] + (pn[1] - x_prev[1]) * keep
        for b in range(self.num_boxes[e]):
            loc = pn - self.box_center[e, b]
            hb = self.box_half[e, b] + margin
            if ti.abs(loc[0]) < hb[0] and ti.abs(loc[1]) < hb[1] and ti.abs(loc[2]) < hb[2]:
                pen = hb - ti.abs(loc)
                ax = 0
                if pen[1] < pen[ax]:
                    ax = 1
                if pen[2] < pen[ax]:
                    ax = 2
                sgn = 1.0 if loc[ax] >= 0.0 else -1.0
                loc[ax] = sgn * hb[ax]
                pn = self.box_center[e, b] + loc
                for a2 in ti.static(range(3)):
                    if a2 != ax:
                        pn[a2] = x_prev[a2] + (pn[a2] - x_prev[a2]) * keep
        return pn

    @ti.func
    def project(self, p, x_prev, st: ti.i32, e: ti.i32, s: ti.i32):
        """Boundary projection of a particle in state st predicted at p (world, m), x_prev its
        position at the start of the substep.  Returns (position, wall distance, wall normal);
        the distance is large and the normal +z for spilled particles."""
        pn = p
        d = 1e3
        nw = ti.Vector([0.0, 0.0, 1.0])
        if st == IN_CUP:
            pn, d, nw = self.project_cavity(p, e, s)
        else:
            pn = self.project_outside(p, x_prev, e, s)
        return pn, d, nw
