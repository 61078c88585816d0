"""policies.nn.diffusion (on diffusers) against a compact reference of the hand-written
equations it replaced: schedule, add_noise, DDIM with and without clipping, EMA warm-up, and a
tiny denoiser trained and sampled both ways."""

from __future__ import annotations

import copy
import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from policies.nn.diffusion import EMA, NoiseScheduler


# -- reference: the equations of the hand-written implementation -----------------------------
def ref_betas(T: int) -> torch.Tensor:
    def f(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor([min(1 - f((i + 1) / T) / f(i / T), 0.999) for i in range(T)],
                        dtype=torch.float64)


def ref_alphas_cumprod(T: int) -> torch.Tensor:
    return torch.cumprod(1.0 - ref_betas(T), 0).float()


def ref_add_noise(abar: torch.Tensor, x0: torch.Tensor, noise: torch.Tensor,
                  t: torch.Tensor) -> torch.Tensor:
    a = abar[t].view(-1, *([1] * (x0.ndim - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


@torch.no_grad()
def ref_ddim(abar: torch.Tensor, eps_fn, shape: tuple[int, ...], cond: torch.Tensor, n: int,
             clip: float | None, generator: torch.Generator) -> torch.Tensor:
    x = torch.randn(shape, generator=generator)
    steps = [i * (len(abar) // n) for i in reversed(range(n))]
    for i, t in enumerate(steps):
        eps = eps_fn(x, torch.full((shape[0],), t, dtype=torch.long), cond)
        a_t = abar[t]
        a_prev = abar[steps[i + 1]] if i + 1 < n else torch.tensor(1.0)
        x0 = (x - (1 - a_t).sqrt() * eps) / a_t.sqrt()
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
            eps = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()
        x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
    return x


def ref_decay(step: int, power: float, inv_gamma: float, max_decay: float) -> float:
    return max(0.0, min(1 - (1 + step / inv_gamma) ** -power, max_decay))


@torch.no_grad()
def ref_ema_update(ema_model: nn.Module, model: nn.Module, decay: float) -> None:
    for e, p in zip(ema_model.parameters(), model.parameters()):
        e.mul_(decay).add_(p.detach(), alpha=1 - decay)
    for e, b in zip(ema_model.buffers(), model.buffers()):
        e.copy_(b)


def max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return (a - b).abs().max().item()


# -- schedule ---------------------------------------------------------------------------------
@pytest.mark.parametrize("T", [20, 100, 1000])
def test_alphas_cumprod_and_timesteps_match(T: int) -> None:
    sched = NoiseScheduler(T)
    ref = ref_alphas_cumprod(T)
    # diffusers computes the same squared-cosine betas (in float32)
    assert torch.equal(sched.ddpm.betas, ref_betas(T).float())
    assert torch.equal(sched.ddim.betas, ref_betas(T).float())
    for got in (sched.alphas_cumprod, sched.ddpm.alphas_cumprod, sched.ddim.alphas_cumprod):
        assert got.dtype == torch.float32
        assert max_diff(got, ref) <= 1e-7
    for n in sorted({1, 4, 10, T // 3, T}):
        assert sched.ddim_timesteps(n) == [i * (T // n) for i in reversed(range(n))]
    for bad in (0, T + 1):
        with pytest.raises(ValueError):
            sched.ddim_timesteps(bad)


def test_add_noise_matches() -> None:
    g = torch.Generator().manual_seed(0)
    sched = NoiseScheduler(100)
    ref = ref_alphas_cumprod(100)
    for shape in ((64, 2), (64, 16, 10)):
        x0, noise = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
        t = torch.randint(0, 100, (shape[0],), generator=g)
        assert max_diff(sched.add_noise(x0, noise, t), ref_add_noise(ref, x0, noise, t)) <= 1e-6


# -- DDIM -------------------------------------------------------------------------------------
MU, SIGMA = torch.tensor([0.6, -0.4, 0.1]), torch.tensor([0.3, 0.8, 1.5])


def gaussian_eps_fn(abar: torch.Tensor):
    """A fixed linear map of x (coefficients by t): the exact eps of N(MU, SIGMA^2) data."""
    def eps_fn(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        a = abar[t].view(-1, 1, 1)
        return (1 - a).sqrt() * (x - a.sqrt() * MU - cond) / (a * SIGMA**2 + 1 - a)
    return eps_fn


@pytest.mark.parametrize("clip", [None, 1.0])
@pytest.mark.parametrize("steps", [10, 100])
def test_ddim_sample_matches(steps: int, clip: float | None) -> None:
    T, shape = 100, (8, 16, 3)
    abar = ref_alphas_cumprod(T)
    eps_fn = gaussian_eps_fn(abar)
    cond = 0.1 * torch.randn(shape, generator=torch.Generator().manual_seed(1))
    got = NoiseScheduler(T, clip).ddim_sample(eps_fn, shape, cond, steps,
                                              generator=torch.Generator().manual_seed(0))
    ref = ref_ddim(abar, eps_fn, shape, cond, steps, clip, torch.Generator().manual_seed(0))
    # finite and O(1) (100 unclipped steps overshoot the data's spread: the first step jumps
    # from alpha_bar 2.4e-7 to 2.4e-4, a discretization error of DDIM itself)
    assert torch.isfinite(ref).all() and ref.abs().max() < 20
    assert max_diff(got, ref) <= 1e-5
    if clip is not None:  # clipping is active (the x0 guess of the first step is far out)
        assert not torch.allclose(ref, ref_ddim(abar, eps_fn, shape, cond, steps, None,
                                                torch.Generator().manual_seed(0)), atol=1e-3)


# -- EMA --------------------------------------------------------------------------------------
class Tiny(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.lin1, self.norm, self.lin2 = nn.Linear(4, 8), nn.BatchNorm1d(8), nn.Linear(8, 3)
        self.frozen = nn.Parameter(torch.randn(5), requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.lin2(torch.relu(self.norm(self.lin1(x)))) + self.frozen[:3]


@pytest.mark.parametrize("power,inv_gamma,max_decay,atol_vs_ref",
                         [(0.75, 1.0, 0.9999, 1e-6), (2 / 3, 0.5, 0.97, 1.5e-6)])
def test_ema_matches(power: float, inv_gamma: float, max_decay: float,
                     atol_vs_ref: float) -> None:
    """Same decays (exactly) and weights. Weights are compared with the old float32 update
    ``e * d + p * (1 - d)`` and with that update in float64: diffusers' ``e - (1 - d) * (e - p)``
    rounds differently and stays closer to float64; with the higher, capped decays of the second
    case the old form is itself 1.2e-6 off float64 after 300 steps."""
    torch.manual_seed(0)
    model = Tiny()
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.05)
    ema = EMA(model, power=power, inv_gamma=inv_gamma, max_decay=max_decay)
    ref_model = copy.deepcopy(model).eval().requires_grad_(False)
    ref64 = copy.deepcopy(ref_model).double()
    g = torch.Generator().manual_seed(1)
    decays, ref_decays, vs_ref, vs_64, resumed = [], [], 0.0, 0.0, None
    for step in range(300):
        x = torch.randn(16, 4, generator=g)
        opt.zero_grad()
        model(x).pow(2).mean().backward()
        opt.step()
        decays.append(ema.decay())
        ref_decays.append(ref_decay(step, power, inv_gamma, max_decay))
        ema.update(model)
        ref_ema_update(ref_model, model, ref_decays[-1])
        ref_ema_update(ref64, model, ref_decays[-1])
        assert ema.step == step + 1 and ema._ema.cur_decay_value == ref_decays[-1]
        if resumed is not None:
            resumed.update(model)
        if step == 149:  # a resumed run continues identically
            resumed = EMA(Tiny(), power=power, inv_gamma=inv_gamma, max_decay=max_decay)
            resumed.load_state_dict(copy.deepcopy(ema.state_dict()))
        state = ema.state_dict()["model"]
        ref_state, state64 = ref_model.state_dict(), ref64.state_dict()
        vs_ref = max(vs_ref, *(max_diff(state[k].double(), ref_state[k].double()) for k in state))
        vs_64 = max(vs_64, *(max_diff(state[k].double(), state64[k].double()) for k in state))
    assert decays == ref_decays
    assert decays[0] == 0.0 and (max_decay < 0.99) == (max(decays) == max_decay)
    assert vs_64 <= 1e-6
    assert vs_ref <= atol_vs_ref
    state = ema.state_dict()
    assert set(state) == {"model", "step"} and state["step"] == 300
    assert state["model"].keys() == model.state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(resumed.state_dict()["model"].values(),
                                                   state["model"].values()))
    assert resumed.step == 300
    # buffers copied, frozen parameters unchanged
    assert torch.equal(state["model"]["norm.running_mean"], model.norm.running_mean)
    assert torch.equal(state["model"]["frozen"], model.frozen)


# -- a tiny denoiser trained and sampled both ways --------------------------------------------
class MLPDenoiser(nn.Module):
    def __init__(self, T: int) -> None:
        super().__init__()
        self.T = T
        self.net = nn.Sequential(nn.Linear(3, 64), nn.Mish(), nn.Linear(64, 2))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([x, (t.float() / self.T)[:, None]], -1))


def toy_data(n: int, g: torch.Generator) -> torch.Tensor:
    """Two 2-D blobs."""
    sign = torch.randint(0, 2, (n, 1), generator=g).float() * 2 - 1
    return sign * torch.tensor([0.6, 0.3]) + 0.1 * torch.randn(n, 2, generator=g)


def train_tiny(add_noise, T: int, steps: int = 50) -> tuple[list[float], MLPDenoiser]:
    torch.manual_seed(0)
    model = MLPDenoiser(T)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(1)
    losses = []
    for _ in range(steps):
        x0 = toy_data(128, g)
        noise = torch.randn(x0.shape, generator=g)
        t = torch.randint(0, T, (x0.shape[0],), generator=g)
        loss = F.mse_loss(model(add_noise(x0, noise, t), t, None), noise)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses, model


@pytest.mark.parametrize("clip", [None, 1.0])
def test_tiny_denoiser_same_losses_and_samples(clip: float | None) -> None:
    T = 100
    sched, abar = NoiseScheduler(T, clip), ref_alphas_cumprod(T)
    ref_losses, _ = train_tiny(lambda x0, n, t: ref_add_noise(abar, x0, n, t), T)
    losses, model = train_tiny(sched.add_noise, T)
    assert max(abs(a - b) for a, b in zip(losses, ref_losses)) <= 1e-5
    assert losses[-1] < losses[0]
    model.eval()
    for steps in (10, 100):
        got = sched.ddim_sample(model, (512, 2), None, steps,
                                generator=torch.Generator().manual_seed(2))
        ref = ref_ddim(abar, model, (512, 2), None, steps, clip,
                       torch.Generator().manual_seed(2))
        assert max_diff(got, ref) <= 1e-5
        assert max_diff(got.mean(0), ref.mean(0)) <= 1e-5
        assert max_diff(got.std(0), ref.std(0)) <= 1e-5
