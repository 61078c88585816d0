"""Configuration of the action autoencoder; ``VAE_PRESETS`` holds the named configurations."""

from __future__ import annotations

from dataclasses import dataclass, field

from policies.data.action_repr import ACTION_DIM, check_action_frame


@dataclass
class VAETrainConfig:
    epochs: int = 600
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.1  # held-out demos for the reconstruction report
    seed: int = 0
    # Rigid chunk augmentation (policies.data.action_repr.rigid_augment): 0 = off, as in
    # the paper. Few demos leave the pose space sparse; moved copies help held-out chunks.
    augment_shift: float = 0.0  # m, per axis
    augment_yaw_deg: float = 0.0


@dataclass
class VAEConfig:
    horizon: int = 32  # action steps per chunk
    action_dim: int = ACTION_DIM
    latent_len: int = 8  # T'
    latent_dim: int = 8  # D_z
    encoder_channels: tuple[int, ...] = (64, 128, 256)
    decoder_hidden: tuple[int, ...] = (512, 512)
    l1_weight: float = 1.0
    l2_weight: float = 1.0
    kl_weight: float = 1e-4
    # The action of step t is the TCP pose of step t + offset: 3 steps (0.15 s) of lead make
    # pd_ee_pose track the recorded path within a few mm on average (see docs/policies.md).
    action_offset: int = 3
    # "world" (the paper) or "goal": chunks in the frame of the step's goal pose
    # (policies.data.action_repr.ACTION_FRAMES); an LDP on this VAE acts in the same frame.
    action_frame: str = "world"
    train: VAETrainConfig = field(default_factory=VAETrainConfig)

    def validate(self) -> None:
        if self.action_dim != ACTION_DIM:
            raise ValueError(f"action_dim must be {ACTION_DIM} (the 10-D EE representation)")
        downs = len(self.encoder_channels) - 1
        if self.horizon != self.latent_len * 2**downs:
            raise ValueError(f"horizon {self.horizon} must equal latent_len {self.latent_len} x "
                             f"2^(len(encoder_channels) - 1) = {self.latent_len * 2**downs}")
        check_action_frame(self.action_frame)
        if min(self.l1_weight, self.l2_weight, self.kl_weight) < 0:
            raise ValueError("loss weights must be >= 0")


VAE_PRESETS: dict[str, VAEConfig] = {
    # The paper: 32x10 chunks -> 8x8 latents, AdamW lr 1e-3, wd 1e-4, batch 64, 600 epochs.
    "paper": VAEConfig(),
    # Small enough to train in minutes on two CPU cores.
    "cpu": VAEConfig(encoder_channels=(32, 64, 128), decoder_hidden=(256, 256),
                     train=VAETrainConfig(epochs=150, augment_shift=0.08, augment_yaw_deg=90.0)),
}
