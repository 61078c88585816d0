"""Data-parallel training: the shards of a global batch, two torchrun processes against one
process with gradient accumulation, rank-0-only files, and an exact resume."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lowlevel_tiny import vae_config
from torch.utils.data import TensorDataset

from policies.training.checkpoint import load_file
from policies.training.distributed import ShardedBatchSampler, shard_seed
from policies.training.training import FitSettings, RunConfig, fit
from policies.vae.modeling_vae import ActionVAE

REPO = Path(__file__).resolve().parents[2]


def test_two_processes_take_the_shards_that_accumulation_takes_in_turn():
    one = ShardedBatchSampler(50, 8, seed=3, accumulation=2)
    ranks = [ShardedBatchSampler(50, 8, seed=3, world_size=2, rank=r) for r in range(2)]
    assert one.steps_per_epoch == ranks[0].steps_per_epoch == 6  # 50 // 8, the rest waits
    for epoch in range(3):
        for sampler in (one, *ranks):
            sampler.set_epoch(epoch)
        micro = list(one)
        assert list(ranks[0]) == micro[0::2] and list(ranks[1]) == micro[1::2]
        seen = [i for batch in micro for i in batch]
        assert len(seen) == len(set(seen)) == 48
    one.set_epoch(2, skip_steps=4)  # resuming mid-epoch starts at its fifth global batch
    assert list(one) == micro[8:]
    assert shard_seed(0, 1, 0) != shard_seed(0, 0, 1) != shard_seed(1, 0, 0)


@pytest.mark.parametrize(("batch", "world", "accumulation", "match"), [
    (31, 2, 1, "batch size 31 must be a positive multiple of world size 2"),
    (32, 1, 3, "gradient accumulation 3 = 3"),
    (32, 1, 0, "gradient accumulation must be >= 1"),
])
def test_a_batch_that_does_not_split_into_shards_is_refused(batch, world, accumulation, match):
    with pytest.raises(ValueError, match=match):
        ShardedBatchSampler(100, batch, seed=0, world_size=world, accumulation=accumulation)


def _losses(out: Path) -> list[float]:
    return [json.loads(line)["train/loss"] for line in (out / "metrics.jsonl").open()]


def test_two_torchrun_processes_match_one_process_with_accumulation(scripted_demo, tmp_path):
    """The same global batch in 2 gloo processes and as 2 micro-batches of one process: the
    same shards, the same per-shard noise, so the same loss curve up to float summation."""
    common = ["cpu", "--data", str(scripted_demo), "--vae.encoder-channels", "16", "16", "16",
              "--vae.decoder-hidden", "128", "--vae.train.batch-size", "32",
              "--vae.train.val-fraction", "0", "--run.max-steps", "6"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    script = str(REPO / "scripts" / "train_vae.py")
    two = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         script, *common, "--run.out", str(tmp_path / "two")],
        env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert two.returncode == 0, two.stderr[-2000:]
    one = subprocess.run(
        [sys.executable, script, *common, "--run.grad-accumulation", "2",
         "--run.out", str(tmp_path / "one")],
        env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert one.returncode == 0, one.stderr[-2000:]
    # Only rank 0 writes: one metrics line per step, one summary line.
    assert len(_losses(tmp_path / "two")) == 6
    assert two.stdout.count('"checkpoint"') == 1
    torch.testing.assert_close(torch.tensor(_losses(tmp_path / "two")),
                               torch.tensor(_losses(tmp_path / "one")), rtol=1e-5, atol=0)
    a, b = (load_file(tmp_path / run / "last.pt")["model"] for run in ("two", "one"))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-6)


class _Interrupted(Exception):
    pass


def _fit_tiny_vae(out: Path, resume: bool, stop_after_epoch: int | None = None) -> dict:
    cfg = vae_config()
    torch.manual_seed(0)
    model = ActionVAE(cfg)
    chunks = torch.randn(96, cfg.horizon, cfg.action_dim)
    model.action_norm.fit(chunks)
    run = RunConfig(out=out, save_every=1, resume=resume,
                    eval_every=1 if stop_after_epoch else 0)

    def interrupt(checkpoint: Path, epoch: int) -> dict[str, float]:
        if epoch == stop_after_epoch:
            raise _Interrupted
        return {}

    settings = FitSettings(
        "vae", {"vae": {}}, epochs=3, batch_size=32, lr=1e-3, weight_decay=0.0, seed=0,
        warmup_steps=2, loss_fn=lambda m, b, g: m.compute_loss(b[0], generator=g),
        evaluate_fn=interrupt if stop_after_epoch else None,
        resume_from=run.resume_checkpoint(), progress=False)
    return fit(model, TensorDataset(chunks), None, settings, run)


def test_a_run_resumed_after_a_crash_continues_exactly(tmp_path):
    straight = _fit_tiny_vae(tmp_path / "straight", resume=False)
    with pytest.raises(_Interrupted):
        _fit_tiny_vae(tmp_path / "crashed", resume=False, stop_after_epoch=1)
    assert load_file(tmp_path / "crashed" / "last.pt")["step"] == 3
    resumed = _fit_tiny_vae(tmp_path / "crashed", resume=True)
    assert straight["steps"] == resumed["steps"] == 9
    assert resumed["losses"] == straight["losses"][3:]
    assert _losses(tmp_path / "crashed")[3:] == straight["losses"][3:]
