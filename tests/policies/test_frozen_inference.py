"""The frozen noise predictor that evaluation runs computes what the module computes."""

from __future__ import annotations

import torch

from policies.training.checkpoint import build_model, read_checkpoint

LOW_LEVEL = "models/fmb_hierarchy/low_level"


def test_frozen_unet_matches_the_module_and_training_keeps_the_module() -> None:
    model = build_model(read_checkpoint(LOW_LEVEL))
    model.eval()
    generator = torch.Generator().manual_seed(0)
    cond_dim = model.obs_encoder.out_dim
    inputs = [(torch.randn(batch, *model.target_shape, generator=generator),
               torch.full((batch,), step, dtype=torch.long),
               torch.randn(batch, cond_dim, generator=generator))
              for batch, step in ((1, 90), (1, 10), (3, 50))]
    with torch.no_grad():
        reference = [model._eps(*args) for args in inputs]
        model.freeze_for_inference()
        frozen = [model._eps(*args) for args in inputs]
    for ref, out in zip(reference, frozen):
        torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    assert len(model._frozen_unets) == 2  # one graph per input shape
    # With gradients on (training), the module runs and gradients reach its weights.
    x, t, cond = inputs[0]
    model._eps(x, t, cond).square().sum().backward()
    assert any(p.grad is not None for p in model.unet.parameters())
