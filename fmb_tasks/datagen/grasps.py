"""Grasp proposals: an analytic antipodal sampler on a segmented object point cloud.

This stands in for AnyGrasp (the paper's learned proposal network, whose weights cannot be had
here). Like it, the sampler returns many 6-DoF parallel-jaw grasps over different approach
directions and contact heights, ranked by a geometric quality, and a diverse subset is kept
rather than the single best one: later stages (judge, planner, screens) choose among them.

Grasp frame (the Panda TCP convention in ManiSkill): z is the approach direction (from the
hand towards the object), y the closing axis (fingers move along +-y), x = y x z. The TCP sits
at the fingertips, so a grasp puts the TCP ``GRASP_DEPTH`` beyond the contacts along z and the
contacts lie on the finger pads; on a wide object the depth shrinks so that the palm clears
the object's far side (the Panda's fingers are only 4.5 cm long).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

# Panda hand, TCP frame (m). Fingers occupy z in [-FINGER_LENGTH, 0] at y = +-(width/2 + ...).
MAX_OPENING = 0.08
FINGER_LENGTH = 0.045
FINGER_HALF_WIDTH = 0.011  # along x
FINGER_THICKNESS = 0.02  # along y, outside the contact
PALM_Z = (-0.105, -FINGER_LENGTH)
PALM_HALF_EXTENT = (0.03, 0.103)  # along x, y
GRASP_DEPTH = 0.015  # preferred depth of the contacts behind the fingertips
PALM_CLEARANCE = 0.006  # m kept between the palm and the object behind the contacts
MIN_GRASP_DEPTH = -0.008  # contacts may sit at most this far beyond the fingertips


@dataclass(frozen=True)
class GraspCandidate:
    position: np.ndarray  # TCP position, world frame (m)
    rotation: np.ndarray  # (3, 3) TCP orientation, columns x, y (closing), z (approach)
    width: float  # distance between the two contacts (m)
    contacts: np.ndarray  # (2, 3) contact points, world frame
    contact_normals: np.ndarray  # (2, 3) outward surface normals at the contacts
    quality: float  # antipodal quality in [0, 1]: worst cosine between normal and closing axis
    meta: dict = field(default_factory=dict)

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def closing_axis(self) -> np.ndarray:
        return self.rotation[:, 1]

    def pose(self) -> np.ndarray:
        """TCP pose as position + wxyz quaternion (SAPIEN convention)."""
        from transforms3d.quaternions import mat2quat

        return np.concatenate([self.position, mat2quat(self.rotation)])

    def offset_pose(self, distance: float) -> np.ndarray:
        """The TCP pose moved ``distance`` back along the approach (a pre-grasp for > 0)."""
        pose = self.pose()
        pose[:3] = self.position - distance * self.approach
        return pose


def gripper_points(candidate: GraspCandidate, opening: float | None = None,
                   spacing: float = 0.004) -> dict[str, np.ndarray]:
    """Points filling the fingers and palm of the gripper at ``candidate`` (world frame).

    ``opening`` is the finger gap (default: the contact width); used for collision checks by
    the judge and for drawing the gripper onto images.
    """
    gap = candidate.width if opening is None else opening

    def box(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        axes = [np.arange(lo[i], hi[i] + 1e-9, spacing) if hi[i] - lo[i] > spacing
                else np.array([(lo[i] + hi[i]) / 2]) for i in range(3)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return grid @ candidate.rotation.T + candidate.position

    half = gap / 2
    fx = FINGER_HALF_WIDTH
    return {
        "finger_left": box(np.array([-fx, half, -FINGER_LENGTH]),
                           np.array([fx, half + FINGER_THICKNESS, 0.0])),
        "finger_right": box(np.array([-fx, -half - FINGER_THICKNESS, -FINGER_LENGTH]),
                            np.array([fx, -half, 0.0])),
        "palm": box(np.array([-PALM_HALF_EXTENT[0], -PALM_HALF_EXTENT[1], PALM_Z[0]]),
                    np.array([PALM_HALF_EXTENT[0], PALM_HALF_EXTENT[1], PALM_Z[1]])),
    }


def voxel_downsample(points: np.ndarray, voxel: float, *extra: np.ndarray) -> tuple:
    """Keep one point per ``voxel``-sized cell (the first), with the matching rows of ``extra``."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, keep = np.unique(keys, axis=0, return_index=True)
    keep = np.sort(keep)
    return (points[keep], *[e[keep] for e in extra])


def estimate_normals(points: np.ndarray, viewpoints: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals by PCA of the ``k`` nearest neighbours, oriented towards the viewpoints.

    A surface a camera saw faces that camera, so ``n . (viewpoint - p) > 0`` resolves the sign;
    ``viewpoints`` is (N, 3), the position of the camera that saw each point.
    """
    if len(points) < k:
        raise ValueError(f"need at least {k} points to estimate normals, got {len(points)}")
    _, idx = cKDTree(points).query(points, k=k)
    neighbours = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", neighbours, neighbours)
    _, vectors = np.linalg.eigh(cov)
    normals = vectors[:, :, 0]  # eigenvector of the smallest eigenvalue
    flip = np.einsum("ni,ni->n", normals, viewpoints - points) < 0
    normals[flip] *= -1
    return normals


@dataclass(frozen=True)
class SamplerSettings:
    num_seeds: int = 300  # surface points tried as the first contact
    approach_angles: int = 12  # approach directions tried about each closing axis
    friction_cone_deg: float = 25.0  # contact normals within this of the closing axis
    # The judge asks for 2 mm of finger clearance per side at least: propose up to that, or the
    # widest cups of the held-out split (7.6 cm cans in an 8 cm gripper) get no proposal.
    max_width: float = MAX_OPENING - 0.004
    pad_half_size: float = 0.008  # contact search half-size across the finger pad (m)
    min_points_per_contact: int = 2


def _frame(closing: np.ndarray, approach: np.ndarray) -> np.ndarray:
    x = np.cross(closing, approach)
    return np.stack([x / np.linalg.norm(x), closing, approach], axis=1)


def sample_antipodal_grasps(points: np.ndarray, normals: np.ndarray, rng: np.random.Generator,
                            settings: SamplerSettings = SamplerSettings()
                            ) -> list[GraspCandidate]:
    """Antipodal parallel-jaw grasps on an object point cloud with outward ``normals``.

    For each seed point p1 (normal n1), the fingers close along y = -n1. The opposing contact is
    the farthest cloud point along y inside the pad-sized column through p1 (where the second
    finger stops); the pair is antipodal when both normals lie within the friction cone of the
    closing line. Each antipodal pair is tried with ``approach_angles`` approach directions
    perpendicular to y.
    """
    points = np.asarray(points, dtype=float)
    normals = np.asarray(normals, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError("points and normals must both be (N, 3)")
    tree = cKDTree(points)
    cos_cone = np.cos(np.deg2rad(settings.friction_cone_deg))
    seeds = rng.choice(len(points), size=min(settings.num_seeds, len(points)), replace=False)
    candidates: list[GraspCandidate] = []
    for i in seeds:
        p1, n1 = points[i], normals[i]
        closing = -n1 / np.linalg.norm(n1)
        # Cloud points near the closing line through p1 within the maximum width.
        near = tree.query_ball_point(p1 + closing * settings.max_width / 2,
                                     r=settings.max_width / 2 + settings.pad_half_size)
        rel = points[near] - p1
        along = rel @ closing
        across = np.linalg.norm(rel - np.outer(along, closing), axis=1)
        column = (across <= settings.pad_half_size) & (along > 0.005)
        if column.sum() < settings.min_points_per_contact:
            continue
        col_idx = np.asarray(near)[column]
        far = col_idx[np.argmax(along[column])]
        width = float((points[far] - p1) @ closing)
        if width > settings.max_width:
            continue
        n2 = normals[far]
        cos1, cos2 = float(-n1 @ closing), float(n2 @ closing)
        if min(cos1, cos2) < cos_cone:
            continue
        middle = 0.5 * (p1 + points[far])
        # Approach directions perpendicular to the closing axis, evenly around it.
        helper = np.array([0.0, 0.0, 1.0]) if abs(closing[2]) < 0.9 else np.array([1.0, 0, 0])
        e1 = np.cross(closing, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(closing, e1)
        phase = rng.uniform(0, 2 * np.pi)
        rel_mid = points - middle
        in_jaw_plane = np.abs(rel_mid @ closing) < PALM_HALF_EXTENT[1]
        for k in range(settings.approach_angles):
            angle = phase + 2 * np.pi * k / settings.approach_angles
            approach = np.cos(angle) * e1 + np.sin(angle) * e2
            # How far the object reaches back towards the palm from the contact line.
            side = np.cross(closing, approach)
            under_palm = in_jaw_plane & (np.abs(rel_mid @ side) < PALM_HALF_EXTENT[0])
            behind = float(np.max(-(rel_mid[under_palm] @ approach), initial=0.0))
            depth = min(GRASP_DEPTH, FINGER_LENGTH - behind - PALM_CLEARANCE)
            if depth < MIN_GRASP_DEPTH:
                continue
            candidates.append(GraspCandidate(
                position=middle + depth * approach,
                rotation=_frame(closing, approach),
                width=width,
                contacts=np.stack([p1, points[far]]),
                contact_normals=np.stack([n1, n2]),
                quality=min(cos1, cos2),
            ))
    return candidates


def select_diverse(candidates: list[GraspCandidate], rng: np.random.Generator,
                   max_count: int = 64, min_distance: float = 0.012,
                   min_angle_deg: float = 25.0) -> list[GraspCandidate]:
    """Greedy non-maximum suppression by quality: a kept grasp differs from every other kept
    one in position by ``min_distance`` or in approach direction by ``min_angle_deg``.

    Qualities are compared in steps of 0.05 and ties are broken at random: on a smooth cup many
    pairs are near-perfectly antipodal, and a strict order would spend the budget on the
    approach variants of one contact pair instead of covering heights and sides.
    """
    tie_break = rng.permutation(len(candidates))
    order = [candidates[i] for i in sorted(range(len(candidates)), key=lambda i: (
        -round(candidates[i].quality / 0.05), tie_break[i]))]
    cos_min = np.cos(np.deg2rad(min_angle_deg))
    kept: list[GraspCandidate] = []
    for cand in order:
        similar = any(np.linalg.norm(cand.position - k.position) < min_distance
                      and cand.approach @ k.approach > cos_min for k in kept)
        if not similar:
            kept.append(cand)
        if len(kept) >= max_count:
            break
    return kept
