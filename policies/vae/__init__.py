"""Action autoencoder (VAE) that compresses 32x10 action chunks to 8x8 latents."""
