"""The networks of the diffusion policies: normalizers, the ResNet-18-GN image encoder, the
observation conditioning, the FiLM 1D U-Net, the noise schedules and EMA, and the chunk model
that LDP and DP share. Imports from ``policies.data`` only."""
