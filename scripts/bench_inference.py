"""Parameters, median latency per inference and peak memory of LDP and DP, side by side.

    python -m scripts.bench_inference --preset cpu --repeats 20
    python -m scripts.bench_inference --preset proprio --repeats 50

Prints one JSON line: per model params, median ms per inference (observation encoding, all
DDIM steps and, for LDP, the VAE decoder; batch 1), peak memory (CUDA: max allocated; CPU:
growth of the process's peak RSS during the model's runs, a rough figure), and the LDP/DP
ratios. Paper (RTX 3090): LDP 300M, 93.94 ms, 1.19 GB; DP 330M, 107.06 ms, 1.33 GB.
"""

from __future__ import annotations

import json
import resource
import statistics
import time
from dataclasses import dataclass

import torch

from fmb_tasks import cli
from policies.data.action_repr import matrix_to_rot6d
from policies.data.dataset import GOAL_DIM, PROPRIO_DIM
from policies.dp.configuration_dp import DP_PRESETS
from policies.dp.modeling_dp import DiffusionPolicy
from policies.ldp.configuration_ldp import LDP_PRESETS
from policies.ldp.modeling_ldp import LatentDiffusionPolicy
from policies.vae.configuration_vae import VAE_PRESETS


@dataclass
class Args:
    preset: str = "paper"
    """An LDP/DP preset: paper, cpu or proprio (proprio pairs with the cpu VAE, as the shipped
    model does)."""
    repeats: int = 10
    warmup: int = 2
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    threads: int | None = None
    """CPU threads (default: torch's)."""


def _fitted(model, device: str):
    # Random but valid statistics: latency does not depend on the weights' values.
    model.obs_encoder.fit(torch.randn(64, PROPRIO_DIM), torch.randn(64, GOAL_DIM))
    chunks = torch.randn(64, model.horizon, 10)
    chunks[..., 3:9] = matrix_to_rot6d(torch.eye(3)).expand(64, model.horizon, 6)
    if hasattr(model, "vae"):
        model.vae.action_norm.fit(chunks)
    model.fit_target_stats(chunks)
    return model.to(device).eval()


def _batch(model, device: str) -> dict[str, torch.Tensor]:
    cfg = model.obs_cfg
    channels = 4 if cfg.use_depth else 3
    batch = {f"image.{cam}": torch.rand(1, cfg.n_obs_steps, channels, cfg.input_size,
                                        cfg.input_size) for cam in cfg.cameras}
    batch["proprio"] = torch.randn(1, cfg.proprio_history, PROPRIO_DIM)
    batch["goal"] = torch.randn(1, GOAL_DIM)
    return {k: v.to(device) for k, v in batch.items()}


def _peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB


def measure(model, args: Args) -> dict[str, float]:
    batch = _batch(model, args.device)
    cuda = args.device.startswith("cuda")
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
    rss_before = _peak_rss_bytes()
    times = []
    for i in range(args.warmup + args.repeats):
        start = time.perf_counter()
        model.predict_chunk(batch)
        if cuda:
            torch.cuda.synchronize()
        if i >= args.warmup:
            times.append(time.perf_counter() - start)
    if cuda:
        peak = torch.cuda.max_memory_allocated()
        memory = {"peak_memory_gb": peak / 1e9, "activation_memory_gb": (peak - base) / 1e9}
    else:
        memory = {"peak_rss_growth_gb": (_peak_rss_bytes() - rss_before) / 1e9,
                  "peak_rss_gb": _peak_rss_bytes() / 1e9}
    params = sum(p.numel() for p in model.parameters())
    return {"params_m": params / 1e6, "median_ms": 1000 * statistics.median(times),
            "ddim_steps": model.diff_cfg.num_inference_steps, **memory}


def main(args: Args) -> None:
    if args.preset not in LDP_PRESETS:
        raise ValueError(f"unknown preset {args.preset!r}; valid: {list(LDP_PRESETS)}")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    with torch.no_grad():
        vae = VAE_PRESETS.get(args.preset, VAE_PRESETS["cpu"])
        ldp = measure(_fitted(LatentDiffusionPolicy(LDP_PRESETS[args.preset], vae), args.device),
                      args)
        dp = measure(_fitted(DiffusionPolicy(DP_PRESETS[args.preset]), args.device), args)
    print(json.dumps({"preset": args.preset, "device": args.device,
                      "threads": torch.get_num_threads(), "ldp": ldp, "dp": dp,
                      "ratio_ldp_over_dp": {"params": ldp["params_m"] / dp["params_m"],
                                            "latency": ldp["median_ms"] / dp["median_ms"]}}))


if __name__ == "__main__":
    cli.run(main, Args)
