"""Virtual orthographic views of a point cloud (RVT's re-rendering) and the lifting of
per-view heatmaps back to a 3D point, in plain torch.

A view box is an axis-aligned box (centre, half extents) in the base frame; points are
normalised to [-1, 1]^3 inside it. Each view looks along one box axis and maps the other two
onto its image; the z-buffer keeps, per pixel, the point nearest to the virtual camera
(``scatter_reduce(amin)`` on depth). Because all views are axis-aligned, a 3D grid with the
image resolution projects onto pixel centres exactly, and the score of every grid point (the
sum of the views' log-probabilities at its projections) is a broadcast sum of 2D maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from policies.keyframe.pointcloud import PointCloud

# Rendered channels: RGB, depth (0 nearest .. 1 farthest), the point's normalised box
# coordinates (RVT's "correspondence" channels), occupancy.
RENDER_CHANNELS = 8


@dataclass(frozen=True)
class View:
    """Image u (columns) and v (rows) follow box axes ``u_axis``/``v_axis`` with signs; the
    camera sits on the ``depth_sign`` side of ``depth_axis`` and looks inwards."""

    u_axis: int
    u_sign: int
    v_axis: int
    v_sign: int
    depth_axis: int
    depth_sign: int


VIEWS: dict[str, View] = {
    # From above: columns along x (away from the robot), rows along y.
    "top": View(u_axis=0, u_sign=1, v_axis=1, v_sign=1, depth_axis=2, depth_sign=1),
    # From in front of the robot (+x), looking back at it: columns along y, up is +z.
    "front": View(u_axis=1, u_sign=1, v_axis=2, v_sign=-1, depth_axis=0, depth_sign=1),
    # From the robot's left (+y): columns along x, up is +z.
    "side": View(u_axis=0, u_sign=1, v_axis=2, v_sign=-1, depth_axis=1, depth_sign=1),
}


def check_views(names: tuple[str, ...] | list[str]) -> list[View]:
    unknown = [n for n in names if n not in VIEWS]
    if unknown:
        raise ValueError(f"unknown views {unknown}; valid views: {', '.join(VIEWS)}")
    return [VIEWS[n] for n in names]


def normalize(points: torch.Tensor, center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) base-frame points -> box coordinates in [-1, 1] inside the (B, 3) boxes."""
    return (points - center[:, None]) / half[:, None]


def project(points_norm: torch.Tensor, view: View, size: int) -> torch.Tensor:
    """(..., 3) box coordinates -> (..., 2) continuous pixel coordinates (u, v); pixel i spans
    [i, i + 1), so integer pixel i has its centre at i + 0.5."""
    u = (view.u_sign * points_norm[..., view.u_axis] + 1) * 0.5 * size
    v = (view.v_sign * points_norm[..., view.v_axis] + 1) * 0.5 * size
    return torch.stack([u, v], dim=-1)


def view_depth(points_norm: torch.Tensor, view: View) -> torch.Tensor:
    """Distance from the view's camera plane, 0 at the near face of the box, 1 at the far."""
    return (1 - view.depth_sign * points_norm[..., view.depth_axis]) * 0.5


def render_views(cloud: PointCloud, center: torch.Tensor, half: torch.Tensor,
                 views: list[View], size: int) -> torch.Tensor:
    """Orthographic z-buffered renders of ``cloud`` inside the (B, 3) boxes ``center`` +-
    ``half``: (B, V, RENDER_CHANNELS, size, size). Points outside the box are dropped."""
    batch, count = cloud.points.shape[:2]
    device = cloud.points.device
    norm = normalize(cloud.points, center, half)
    keep = (cloud.valid & (norm.abs() <= 1).all(-1)).reshape(-1)
    # Drop everything outside the box once: a zoomed-in box keeps a small part of the cloud.
    ids = keep.nonzero()[:, 0]  # ids into the flattened (B * N) cloud
    batch_ids = ids // count
    points = norm.reshape(-1, 3)[ids]
    colors = cloud.colors.reshape(-1, 3)[ids]
    images = []
    for view in views:
        pixel = torch.clamp(project(points, view, size).floor().long(), 0, size - 1)
        depth = view_depth(points, view)
        index = (batch_ids * size + pixel[:, 1]) * size + pixel[:, 0]
        zbuffer = torch.full((batch * size * size,), float("inf"), device=device)
        zbuffer = zbuffer.scatter_reduce(0, index, depth, reduce="amin")
        # Among the points at the minimum depth of their pixel, keep the highest id so that
        # exact ties resolve deterministically.
        nearest = (depth <= zbuffer[index]).nonzero()[:, 0]
        winner = torch.full((batch * size * size,), -1, dtype=torch.long, device=device)
        winner = winner.scatter_reduce(0, index[nearest], nearest, reduce="amax")
        hit = (winner >= 0).nonzero()[:, 0]
        src = winner[hit]
        features = torch.zeros(batch * size * size, RENDER_CHANNELS, device=device)
        features[:, 3] = 1.0  # empty pixels read as far away
        features[hit] = torch.cat([colors[src], zbuffer[hit, None], points[src],
                                   torch.ones(len(hit), 1, device=device)], 1)
        images.append(features.reshape(batch, size, size, RENDER_CHANNELS).permute(0, 3, 1, 2))
    return torch.stack(images, dim=1)


def target_heatmaps(points_norm: torch.Tensor, views: list[View], size: int,
                    sigma_px: float) -> torch.Tensor:
    """(B, 3) box coordinates -> (B, V, size, size) Gaussian target distributions (sum 1)."""
    centers = torch.arange(size, dtype=points_norm.dtype, device=points_norm.device) + 0.5
    maps = []
    for view in views:
        uv = project(points_norm, view, size)
        du = (centers[None, :] - uv[:, 0:1]) ** 2  # (B, size) along u
        dv = (centers[None, :] - uv[:, 1:2]) ** 2  # along v
        logits = -(dv[:, :, None] + du[:, None, :]) / (2 * sigma_px**2)
        maps.append(torch.softmax(logits.reshape(len(uv), -1), -1).reshape(-1, size, size))
    return torch.stack(maps, dim=1)


def lift_heatmaps(logits: torch.Tensor, views: list[View]) -> tuple[torch.Tensor, torch.Tensor]:
    """Best 3D point for (B, V, S, S) heatmap logits: the centre of the S^3 box-grid cell whose
    projections maximise the summed per-view log-softmax. Returns ((B, 3) box coordinates,
    (B,) the best score)."""
    batch, _, size, _ = logits.shape
    log_prob = torch.log_softmax(logits.reshape(batch, len(views), -1), -1).reshape(logits.shape)
    score = torch.zeros(batch, size, size, size, dtype=logits.dtype, device=logits.device)
    for i, view in enumerate(views):
        grid = log_prob[:, i]  # (B, v, u)
        if view.u_sign < 0:
            grid = grid.flip(-1)
        if view.v_sign < 0:
            grid = grid.flip(-2)
        # grid is now indexed [i_v, i_u] by the grid indices of the view's two axes; put the
        # axes in place and broadcast along the depth axis.
        shape = [batch, 1, 1, 1]
        shape[1 + view.v_axis], shape[1 + view.u_axis] = size, size
        if view.v_axis > view.u_axis:
            grid = grid.transpose(-1, -2)  # now [i_u, i_v] with u the lower axis
        score = score + grid.reshape(shape)
    best, flat = score.reshape(batch, -1).max(-1)
    idx = torch.stack([flat // (size * size), (flat // size) % size, flat % size], -1)
    return (idx.to(logits.dtype) + 0.5) / size * 2 - 1, best
