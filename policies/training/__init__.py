"""Training and the files it writes: the one training loop, data parallelism over torchrun,
checkpoints and pretrained folders, and the registry of model types that the policy packages
fill. Imports from ``policies.data`` and ``policies.nn`` only."""
