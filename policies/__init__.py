"""Policies for FMB: the scripted mover and the planner expert (privileged), the learned low
levels (VAE + Latent Diffusion Policy, Diffusion Policy), the RVT-style keyframe policy and the
hierarchy that joins them; ``policies.registry.make_policy`` builds any of them by name or from a
checkpoint."""

from policies import dp, ldp, vae  # noqa: E402, F401  (register their model types)
