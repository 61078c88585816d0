"""Diffusion Policy baseline: the same conditioning and U-Net, diffusing raw 32x10 chunks."""
