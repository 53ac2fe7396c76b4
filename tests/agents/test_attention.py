"""Gumbel-sigmoid straight-through attention and the U-Net."""

from __future__ import annotations

import pytest
import torch

from pad_sim.agents.attention import AttentionUNet, gumbel_noise, gumbel_sigmoid


def test_forward_is_exactly_binary() -> None:
    z = torch.linspace(-6, 6, 4001, requires_grad=True)
    a = gumbel_sigmoid(
        z, temperature=0.7, generator=torch.Generator().manual_seed(0), training=True
    )
    assert set(a.detach().unique().tolist()) <= {0.0, 1.0}
    assert ((a == 0) | (a == 1)).all()


def test_mean_matches_sigmoid() -> None:
    z = torch.tensor([-3.0, -1.0, 0.0, 0.5, 2.0])
    n = 40_000
    gen = torch.Generator().manual_seed(1)
    a = gumbel_sigmoid(z.expand(n, -1).contiguous(), temperature=1.0, generator=gen, training=True)
    p = torch.sigmoid(z)
    se = (p * (1 - p) / n).sqrt()
    assert torch.all((a.mean(0) - p).abs() < 5 * se + 1e-4), (a.mean(0), p)


@pytest.mark.parametrize("temperature", [0.5, 1.0, 2.0])
def test_gradient_is_the_relaxation_gradient(temperature: float) -> None:
    z = torch.randn(3, 7, generator=torch.Generator().manual_seed(2)) * 2
    w = torch.randn(3, 7, generator=torch.Generator().manual_seed(3))  # arbitrary upstream grad
    z1 = z.clone().requires_grad_(True)
    a = gumbel_sigmoid(
        z1, temperature=temperature, generator=torch.Generator().manual_seed(4), training=True
    )
    (a * w).sum().backward()
    # the relaxation with the same noise: sigmoid((z + g0 - g1) / K), g0 - g1 ~ Logistic
    g0, g1 = gumbel_noise(z.shape, generator=torch.Generator().manual_seed(4))
    z2 = z.clone().requires_grad_(True)
    soft = torch.sigmoid((z2 + g0 - g1) / temperature)
    (soft * w).sum().backward()
    torch.testing.assert_close(z1.grad, z2.grad, rtol=1e-5, atol=1e-6)
    # and the forward value is the hard decision of that same relaxation
    torch.testing.assert_close(a.detach(), (soft.detach() >= 0.5).float())


def test_scaled_noise_mean_is_sigmoid_of_z_over_scale() -> None:
    z = torch.tensor([-1.0, -0.2, 0.3, 1.5])
    n, scale = 40_000, 0.25
    a = gumbel_sigmoid(z.expand(n, -1).contiguous(), temperature=1.0, training=True,
                       generator=torch.Generator().manual_seed(5), noise_scale=scale)
    p = torch.sigmoid(z / scale)
    se = (p * (1 - p) / n).sqrt()
    assert torch.all((a.mean(0) - p).abs() < 5 * se + 1e-4), (a.mean(0), p)


@pytest.mark.parametrize("temperature", [0.5, 2.0])
def test_zero_noise_trains_on_the_inference_mask(temperature: float) -> None:
    z = torch.tensor([-3.0, -1e-3, 0.0, 1e-3, 0.7, 4.0])
    z1 = z.clone().requires_grad_(True)
    a = gumbel_sigmoid(z1, temperature=temperature, training=True, noise_scale=0.0,
                       generator=torch.Generator().manual_seed(0))
    assert a.detach().tolist() == gumbel_sigmoid(z, temperature=1.0, training=False).tolist()
    a.sum().backward()
    s = torch.sigmoid(z / temperature)
    torch.testing.assert_close(z1.grad, s * (1 - s) / temperature)
    with pytest.raises(ValueError, match="noise_scale"):
        gumbel_sigmoid(z, temperature=1.0, training=True, noise_scale=-0.1)


def test_inference_is_deterministic_threshold() -> None:
    z = torch.tensor([-1e-3, 0.0, 1e-3, -5.0, 5.0])
    a = gumbel_sigmoid(z, temperature=1.0, training=False)
    assert a.tolist() == [0.0, 1.0, 1.0, 0.0, 1.0]


def test_soft_mode_and_extreme_logits_are_finite() -> None:
    z = torch.tensor([-200.0, -30.0, 0.0, 30.0, 200.0], requires_grad=True)
    s = gumbel_sigmoid(
        z, temperature=1.0, hard=False, training=True, generator=torch.Generator().manual_seed(0)
    )
    assert torch.isfinite(s).all() and ((s >= 0) & (s <= 1)).all()
    s.sum().backward()
    assert torch.isfinite(z.grad).all()
    with pytest.raises(ValueError, match="temperature"):
        gumbel_sigmoid(z, temperature=0.0, training=True)


def test_bf16_logits_keep_dtype_and_binary() -> None:
    z = torch.randn(64).to(torch.bfloat16)
    a = gumbel_sigmoid(
        z, temperature=1.0, training=True, generator=torch.Generator().manual_seed(0)
    )
    assert a.dtype == torch.bfloat16 and ((a == 0) | (a == 1)).all()


def test_unet_shape_and_initial_bias() -> None:
    net = AttentionUNet(in_channels=8, width=4, init_logit=2.0).eval()
    out = net(torch.zeros(2, 8, 16, 12))
    assert out.shape == (2, 1, 16, 12)
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.zeros(1, 8, 18, 12))
