"""The keyframe policy: RVT-2's coarse-to-fine multi-view transformer in plain PyTorch.

Pipeline (the same for training and inference; see ``docs/keyframe_policy.md``):

1. fuse the cameras' RGB-D into a base-frame point cloud, (augment,) crop to the workspace;
2. stage one renders top/front/side orthographic views of the whole workspace and predicts a
   heatmap per view; the heatmaps are lifted to the best 3D point;
3. stage two re-renders a small cube around that estimate (around the noisy target while
   training), predicts finer heatmaps -> the final translation, and, from the stage-two
   features at that point in every view plus a global feature, the rotation bins
   (yaw, pitch, roll about the side-grasp reference) and the gripper state.

Language enters as learned token embeddings attending jointly with the image patches; the
task phase (before / after the grasp) is one more learned token.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from policies.data.action_repr import rot6d_to_matrix
from policies.keyframe.configuration_keyframe import KeyframeConfig
from policies.keyframe.pointcloud import (
    PointCloud,
    base_to_world,
    crop,
    fuse_cameras,
    random_se3_augmentation,
    world_to_base,
)
from policies.keyframe.render import (
    RENDER_CHANNELS,
    check_views,
    lift_heatmaps,
    normalize,
    project,
    render_views,
    target_heatmaps,
)
from policies.keyframe.rotation import (
    angles_to_bins,
    bins_to_angles,
    grasp_euler_to_matrix,
    matrix_to_grasp_euler,
    matrix_to_quat,
    quat_to_matrix,
)
from policies.training.checkpoint import is_pretrained_folder, load_file, read_pretrained

PHASE_COUNT = 2
GRIPPER_CLASSES = 2
POLICY_TYPE = "keyframe"


class MultiViewTransformer(nn.Module):
    """One RVT stage: per-view patch tokens, attention within views, then jointly with the
    language and phase tokens; a convolutional decoder back to per-view heatmaps."""

    def __init__(self, config: KeyframeConfig, with_heads: bool) -> None:
        super().__init__()
        self.config = config
        views, size, patch = len(config.views), config.view_size, config.patch_size
        dim, channels = config.dim, config.decoder_channels
        self.grid = size // patch
        in_channels = RENDER_CHANNELS + 2  # + the pixel's (u, v) position, as RVT adds
        self.stem = nn.Sequential(nn.Conv2d(in_channels, channels, 3, padding=1), nn.GELU())
        self.patchify = nn.Conv2d(channels, dim, patch, stride=patch)
        self.patch_pos = nn.Parameter(torch.zeros(1, 1, self.grid * self.grid, dim))
        self.view_embed = nn.Parameter(torch.zeros(1, views, 1, dim))
        self.token_embed = nn.Embedding(config.vocab_size, dim, padding_idx=0)
        self.token_pos = nn.Parameter(torch.zeros(1, config.max_tokens, dim))
        self.phase_embed = nn.Embedding(PHASE_COUNT, dim)
        for p in (self.patch_pos, self.view_embed, self.token_pos):
            nn.init.trunc_normal_(p, std=0.02)

        def layer() -> nn.TransformerEncoderLayer:
            return nn.TransformerEncoderLayer(dim, config.heads, int(dim * config.mlp_ratio),
                                              config.dropout, activation="gelu",
                                              batch_first=True, norm_first=True)

        self.view_layers = nn.ModuleList(layer() for _ in range(config.layers_per_view))
        self.joint_layers = nn.ModuleList(layer() for _ in range(config.layers_joint))
        self.norm = nn.LayerNorm(dim)
        self.unpatch = nn.Conv2d(dim, channels, 1)
        self.decoder = nn.Sequential(
            nn.Conv2d(2 * channels, channels, 3, padding=1), nn.GELU(),
            nn.Conv2d(channels, channels, 3, padding=1), nn.GELU())
        self.heatmap = nn.Conv2d(channels, 1, 1)
        self.with_heads = with_heads
        if with_heads:
            self.head = nn.Sequential(
                nn.Linear(views * channels + 2 * dim, config.head_hidden), nn.GELU(),
                nn.Linear(config.head_hidden, config.head_hidden), nn.GELU(),
                nn.Linear(config.head_hidden, rotation_outputs(config) + GRIPPER_CLASSES))
        coords = (torch.arange(size, dtype=torch.float32) + 0.5) / size * 2 - 1
        v, u = torch.meshgrid(coords, coords, indexing="ij")
        self.register_buffer("pixel_coords", torch.stack([u, v])[None], persistent=False)

    def forward(self, images: torch.Tensor, tokens: torch.Tensor,
                phase: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``images`` (B, V, C, S, S) renders, ``tokens`` (B, L) ids, ``phase`` (B,) ->
        heatmap logits (B, V, S, S), decoder features (B, V, D, S, S), global (B, 2 dim)."""
        batch, views, _, size, _ = images.shape
        x = images.flatten(0, 1)
        x = torch.cat([x, self.pixel_coords.expand(len(x), -1, -1, -1)], 1)
        skip = self.stem(x)
        patches = self.patchify(skip).flatten(2).transpose(1, 2)  # (B V, T, dim)
        patches = patches.reshape(batch, views, -1, self.config.dim)
        patches = patches + self.patch_pos + self.view_embed
        # Attention within each view first: local geometry before cross-view reasoning.
        within = patches.flatten(0, 1)
        for block in self.view_layers:
            within = block(within)
        lang = self.token_embed(tokens) + self.token_pos[:, : tokens.shape[1]]
        phase_token = self.phase_embed(phase)[:, None]
        seq = torch.cat([lang, phase_token, within.reshape(batch, -1, self.config.dim)], 1)
        pad = torch.cat([tokens == 0, torch.zeros(batch, 1 + views * self.grid**2,
                                                  dtype=torch.bool, device=tokens.device)], 1)
        for block in self.joint_layers:
            seq = block(seq, src_key_padding_mask=pad)
        seq = self.norm(seq)
        n_lang = tokens.shape[1]
        image_tokens = seq[:, n_lang + 1:]
        global_feature = torch.cat([seq[:, n_lang], image_tokens.max(1).values], -1)
        grid = image_tokens.reshape(batch * views, self.grid, self.grid, -1).permute(0, 3, 1, 2)
        up = F.interpolate(self.unpatch(grid), size=(size, size), mode="bilinear",
                           align_corners=False)
        features = self.decoder(torch.cat([up, skip], 1))
        logits = self.heatmap(features)[:, 0].reshape(batch, views, size, size)
        return logits, features.reshape(batch, views, -1, size, size), global_feature

    def predict_heads(self, features: torch.Tensor, global_feature: torch.Tensor,
                      uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Rotation output (B, 3, bins) logits or (B, 6) raw 6D rotation, per
        ``config.rotation_head``, and gripper logits (B, 2) from the decoder features at pixel
        coordinates ``uv`` (B, V, 2) of every view."""
        batch, views, channels, size, _ = features.shape
        grid = (uv / size * 2 - 1).reshape(batch * views, 1, 1, 2)
        local = F.grid_sample(features.flatten(0, 1), grid, align_corners=False)
        local = local.reshape(batch, views * channels)
        out = self.head(torch.cat([local, global_feature], -1))
        n_rot = rotation_outputs(self.config)
        rot = out[:, :n_rot]
        if self.config.rotation_head == "bins":
            rot = rot.reshape(batch, 3, self.config.num_rotation_bins)
        return rot, out[:, n_rot:]


def rotation_outputs(config: KeyframeConfig) -> int:
    return 3 * config.num_rotation_bins if config.rotation_head == "bins" else 6


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over (B, V) of the cross-entropy between per-view heatmaps and target maps."""
    log_prob = torch.log_softmax(logits.flatten(2), -1)
    return -(target.flatten(2) * log_prob).sum(-1).mean()


class KeyframePolicy(nn.Module):
    def __init__(self, config: KeyframeConfig) -> None:
        super().__init__()
        self.config = config
        self.views = check_views(config.views)
        self.coarse = MultiViewTransformer(config, with_heads=False)
        self.fine = MultiViewTransformer(config, with_heads=True)
        lo = torch.tensor(config.workspace_min)
        hi = torch.tensor(config.workspace_max)
        self.register_buffer("ws_center", (lo + hi) / 2, persistent=False)
        self.register_buffer("ws_half", (hi - lo) / 2, persistent=False)

    # ------------------------------------------------------------------ preprocessing --
    def point_cloud(self, obs: dict[str, Any]) -> PointCloud:
        cfg = self.config
        cloud = fuse_cameras(obs, cfg.cameras, cfg.base_pos, cfg.base_quat, cfg.max_depth)
        return cloud.to(self.ws_center.device)

    def targets_in_base(self, pos_world: torch.Tensor,
                        quat_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cfg = self.config
        pos = world_to_base(pos_world.float(), cfg.base_pos, cfg.base_quat)
        base_rot = quat_to_matrix(torch.as_tensor(cfg.base_quat, dtype=torch.float32))
        rot = base_rot.T.to(pos) @ quat_to_matrix(quat_world.float().to(pos))
        return pos, rot

    def _augment(self, cloud: PointCloud, pos: torch.Tensor, rot: torch.Tensor,
                 generator: torch.Generator | None) -> tuple[PointCloud, torch.Tensor,
                                                             torch.Tensor]:
        cfg = self.config
        if cfg.aug_yaw_deg <= 0 and not any(cfg.aug_translation):
            return cloud, pos, rot
        new_cloud, new_pos, new_rot, _ = random_se3_augmentation(
            cloud, pos, rot, cfg.aug_translation, cfg.aug_yaw_deg, self.ws_center.tolist(),
            generator)
        # A sample whose target would leave the workspace keeps its original geometry: the
        # heatmaps cannot point outside the views.
        inside = ((new_pos - self.ws_center).abs() < 0.95 * self.ws_half).all(-1)
        keep = inside[:, None]
        points = torch.where(keep[..., None], new_cloud.points, cloud.points)
        return (PointCloud(points, cloud.colors, cloud.valid), torch.where(keep, new_pos, pos),
                torch.where(keep[..., None], new_rot, rot))

    def _fine_box(self, center: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        half = torch.full_like(center, self.config.fine_half_extent)
        return center, half

    def _render(self, cloud: PointCloud, center: torch.Tensor, half: torch.Tensor
                ) -> torch.Tensor:
        return render_views(cloud, center, half, self.views, self.config.view_size)

    def _batch_inputs(self, obs: dict[str, Any], phase: torch.Tensor | int
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        device = self.ws_center.device
        tokens = torch.as_tensor(obs["extra"]["instruction_tokens"], device=device).long()
        if tokens.dim() == 1:
            raise ValueError("observations must be batched: instruction_tokens (B, L)")
        phase = torch.as_tensor(phase, device=device).long().reshape(-1)
        if phase.numel() == 1:
            phase = phase.expand(len(tokens))
        if ((phase < 0) | (phase >= PHASE_COUNT)).any():
            raise ValueError(f"phase must be 0 (before grasp) or 1 (after grasp), got "
                             f"{phase.tolist()}")
        return tokens, phase

    # ---------------------------------------------------------------------- training --
    def compute_loss(self, batch: dict[str, Any], augment: bool = True,
                     generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Losses of a collated batch (see ``dataset.collate``): heatmap cross-entropies of
        both stages, rotation-bin and gripper cross-entropies of stage two."""
        cfg = self.config
        device = self.ws_center.device
        tokens, phase = self._batch_inputs(batch["obs"], batch["phase"])
        cloud = self.point_cloud(batch["obs"])
        pos, rot = self.targets_in_base(batch["target_pos"].to(device),
                                        batch["target_quat"].to(device))
        if augment:
            cloud, pos, rot = self._augment(cloud, pos, rot, generator)
        cloud = crop(cloud, cfg.workspace_min, cfg.workspace_max)
        size = cfg.view_size
        batch_size = len(pos)
        ws_center = self.ws_center.expand(batch_size, 3)
        ws_half = self.ws_half.expand(batch_size, 3)

        coarse_logits, _, _ = self.coarse(self._render(cloud, ws_center, ws_half), tokens, phase)
        coarse_target = target_heatmaps(normalize(pos[:, None], ws_center, ws_half)[:, 0],
                                        self.views, size, cfg.heatmap_sigma_px)

        noise = (torch.rand(batch_size, 3, generator=generator) * 2 - 1).to(device)
        center, half = self._fine_box(pos + noise * cfg.fine_center_noise)
        fine_logits, features, global_feature = self.fine(self._render(cloud, center, half),
                                                          tokens, phase)
        fine_norm = normalize(pos[:, None], center, half)[:, 0]
        fine_target = target_heatmaps(fine_norm, self.views, size, cfg.heatmap_sigma_px)
        uv = torch.stack([project(fine_norm, v, size) for v in self.views], 1)
        rot_logits, grip_logits = self.fine.predict_heads(features, global_feature, uv)
        if cfg.rotation_head == "bins":
            rot_bins = angles_to_bins(matrix_to_grasp_euler(rot), cfg.num_rotation_bins)
            rotation_loss = F.cross_entropy(rot_logits.flatten(0, 1), rot_bins.flatten())
        else:
            # Squared Frobenius distance of the Gram-Schmidt rotation: 4 (1 - cos angle)
            # for small residuals, bounded, and smooth everywhere on SO(3).
            rotation_loss = (rot6d_to_matrix(rot_logits) - rot).pow(2).sum((-1, -2)).mean()
        losses = {
            "coarse_heatmap": soft_cross_entropy(coarse_logits, coarse_target),
            "fine_heatmap": soft_cross_entropy(fine_logits, fine_target),
            "rotation": rotation_loss,
            "gripper": F.cross_entropy(grip_logits, batch["gripper"].to(device)),
        }
        losses["total"] = sum(losses.values())
        return losses

    # --------------------------------------------------------------------- inference --
    @torch.no_grad()
    def predict(self, obs: dict[str, Any], phase: torch.Tensor | int) -> dict[str, torch.Tensor]:
        """Next keyframe for a batched observation: ``pos`` (B, 3) and ``quat`` (B, 4, wxyz)
        in the world frame, ``gripper`` (B,) class (0 open, 1 closed), plus the coarse
        estimate and the base-frame pose for inspection."""
        cfg = self.config
        tokens, phase = self._batch_inputs(obs, phase)
        cloud = crop(self.point_cloud(obs), cfg.workspace_min, cfg.workspace_max)
        batch_size = len(tokens)
        ws_center = self.ws_center.expand(batch_size, 3)
        ws_half = self.ws_half.expand(batch_size, 3)
        coarse_logits, _, _ = self.coarse(self._render(cloud, ws_center, ws_half), tokens, phase)
        coarse_norm, _ = lift_heatmaps(coarse_logits, self.views)
        coarse_pos = ws_center + coarse_norm * ws_half
        center, half = self._fine_box(coarse_pos)
        fine_logits, features, global_feature = self.fine(self._render(cloud, center, half),
                                                          tokens, phase)
        fine_norm, _ = lift_heatmaps(fine_logits, self.views)
        pos_base = center + fine_norm * half
        uv = torch.stack([project(fine_norm, v, cfg.view_size) for v in self.views], 1)
        rot_logits, grip_logits = self.fine.predict_heads(features, global_feature, uv)
        if cfg.rotation_head == "bins":
            rot_base = grasp_euler_to_matrix(bins_to_angles(rot_logits.argmax(-1),
                                                            cfg.num_rotation_bins))
        else:
            rot_base = rot6d_to_matrix(rot_logits)
        base_rot = quat_to_matrix(torch.as_tensor(cfg.base_quat, dtype=torch.float32)).to(
            rot_base)
        return {
            "pos": base_to_world(pos_base, cfg.base_pos, cfg.base_quat),
            "quat": matrix_to_quat(base_rot @ rot_base),
            "gripper": grip_logits.argmax(-1),
            "coarse_pos": base_to_world(coarse_pos, cfg.base_pos, cfg.base_quat),
            "pos_base": pos_base,
            "rot_base": rot_base,
        }


def num_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu"
                    ) -> tuple[KeyframePolicy, dict[str, Any]]:
    """A keyframe policy (eval mode) and its checkpoint, from a training checkpoint file or a
    pretrained folder; weights only, never code."""
    path = Path(path)
    checkpoint = read_pretrained(path) if is_pretrained_folder(path) else load_file(path)
    kind = checkpoint.get("policy_type") if isinstance(checkpoint, dict) else None
    if kind != POLICY_TYPE:
        raise ValueError(f"{path} holds policy type {kind!r}, not {POLICY_TYPE!r}")
    model = KeyframePolicy(KeyframeConfig.from_dict(checkpoint["config"])).to(device)
    model.load_state_dict(checkpoint["model"])
    model.eval()
    return model, checkpoint
