"""Latent Diffusion Policy: diffusion over the action autoencoder's 8x8 latents."""
