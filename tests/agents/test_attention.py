"""Gumbel-sigmoid straight-through attention and the U-Net."""

from __future__ import annotations

import pytest
import torch

from pad_sim.agents.attention import (
    AttentionUNet,
    expand_tiles,
    gumbel_noise,
    gumbel_sigmoid,
    keep_count,
    top_k_attention,
)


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


def test_tile_noise_is_the_tile_level_draw_spread_over_each_block() -> None:
    # a parity with the independent path: sample a (2, 1, 3, 5) tile-level mask with the same
    # generator seed, then repeat each decision over its 4 x 4 block
    zt = torch.randn(2, 1, 3, 5, generator=torch.Generator().manual_seed(5)) * 2
    z = zt.repeat_interleave(4, -2).repeat_interleave(4, -1).requires_grad_(True)
    a = gumbel_sigmoid(z, temperature=0.7, generator=torch.Generator().manual_seed(6),
                       training=True, tile=4)
    at = gumbel_sigmoid(zt, temperature=0.7, generator=torch.Generator().manual_seed(6),
                        training=True)
    assert torch.equal(a.detach(), expand_tiles(at, 4))
    assert 0 < a.detach().mean() < 1  # both decisions occur: the test can tell them apart


def test_tile_gradient_is_the_sum_of_its_cells() -> None:
    zt = (torch.randn(1, 1, 2, 3, generator=torch.Generator().manual_seed(7)) * 2)
    w = torch.randn(1, 1, 8, 12, generator=torch.Generator().manual_seed(8))
    zt1 = zt.clone().requires_grad_(True)
    a = gumbel_sigmoid(expand_tiles(zt1, 4), temperature=1.5, training=True, tile=4,
                       generator=torch.Generator().manual_seed(9))
    (a * w).sum().backward()
    # the relaxation's derivative at the tile's logit and noise, times its cells' upstream sum
    g0, g1 = gumbel_noise(zt.shape, generator=torch.Generator().manual_seed(9))
    soft = torch.sigmoid((torch.nn.functional.logsigmoid(zt) - torch.nn.functional.logsigmoid(-zt)
                          + g0 - g1) / 1.5)
    block_sum = torch.nn.functional.avg_pool2d(w, 4) * 16
    torch.testing.assert_close(zt1.grad, soft * (1 - soft) / 1.5 * block_sum)


def test_tile_must_divide_the_logits() -> None:
    with pytest.raises(ValueError, match="tile 4 must divide"):
        gumbel_sigmoid(torch.zeros(1, 1, 6, 8), temperature=1.0, training=True, tile=4)
    with pytest.raises(ValueError, match="positive int"):
        AttentionUNet(in_channels=3, width=4, tile=0)


def test_tile_unet_logits_are_the_block_means_of_the_cell_logits() -> None:
    torch.manual_seed(10)
    cell = AttentionUNet(in_channels=3, width=4).eval()
    tiled = AttentionUNet(in_channels=3, width=4, tile=4).eval()
    tiled.load_state_dict(cell.state_dict())  # the same weights: tile adds no parameter
    x = torch.randn(2, 3, 16, 24)
    zc, zt = cell(x), tiled(x)
    assert zt.shape == (2, 1, 4, 6)
    torch.testing.assert_close(zt[0, 0, 1, 2], zc[0, 0, 4:8, 8:12].mean())
    torch.testing.assert_close(zt, torch.nn.functional.avg_pool2d(zc, 4))


# --- the top-k mask (ModelConfig.attention_keep) -------------------------------------------------


@pytest.mark.parametrize("keep,n,k", [(0.05, 240, 12), (0.05, 100, 5), (0.051, 100, 6),
                                      (0.001, 50, 1), (0.99, 10, 10)])
def test_keep_count_is_the_ceiling_of_the_share(keep: float, n: int, k: int) -> None:
    assert keep_count(keep, n) == k


def test_top_k_inference_is_the_k_largest_logits() -> None:
    z = torch.tensor([[0.1, 3.0, -2.0, 0.5, 0.2], [-9.0, -8.0, -7.0, -6.5, -6.0]])
    a = top_k_attention(z, keep=0.4, temperature=1.0, training=False)
    # k = ceil(0.4 * 5) = 2 per frame, whatever the logits' sign (the second frame is all < 0)
    assert a.tolist() == [[0.0, 1.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0, 1.0]]


@pytest.mark.parametrize("training,noise", [(True, 1.0), (True, 0.3), (True, 0.0), (False, 1.0)])
def test_top_k_keeps_exactly_k_of_every_frame(training: bool, noise: float) -> None:
    z = torch.randn(6, 1, 12, 20, generator=torch.Generator().manual_seed(0)) * 4 - 30
    a = top_k_attention(z, keep=0.05, temperature=0.5, training=training, noise_scale=noise,
                        generator=torch.Generator().manual_seed(1))
    assert a.shape == z.shape
    assert set(a.unique().tolist()) <= {0.0, 1.0}
    assert a.flatten(1).sum(1).tolist() == [12.0] * 6  # ceil(0.05 * 240)


@pytest.mark.parametrize("temperature", [0.5, 2.0])
def test_top_k_gradient_is_the_relaxation_at_the_frames_boundary(temperature: float) -> None:
    z = torch.tensor([[0.1, 3.0, -2.0, 0.5, 0.2]])
    w = torch.tensor([[1.0, -2.0, 0.5, 3.0, -1.0]])  # an arbitrary upstream gradient
    z1 = z.clone().requires_grad_(True)
    a = top_k_attention(z1, keep=0.4, temperature=temperature, training=True, noise_scale=0.0)
    (a * w).sum().backward()
    tau = (0.5 + 0.2) / 2  # between the 2nd and 3rd largest logits
    s = torch.sigmoid((z - tau) / temperature)
    torch.testing.assert_close(z1.grad, w * s * (1 - s) / temperature)
    assert a.detach().tolist() == [[0.0, 1.0, 0.0, 1.0, 0.0]]


def test_top_k_noise_is_the_gumbel_sigmoids_logistic_noise() -> None:
    z = torch.randn(4, 30, generator=torch.Generator().manual_seed(2))
    z1 = z.clone().requires_grad_(True)
    a = top_k_attention(z1, keep=0.2, temperature=1.0, training=True,
                        generator=torch.Generator().manual_seed(3))
    g0, g1 = gumbel_noise(z.shape, generator=torch.Generator().manual_seed(3))
    y = z + g0 - g1
    want = top_k_attention(y, keep=0.2, temperature=1.0, training=False)
    assert torch.equal(a.detach(), want)
    a.sum().backward()
    top = y.topk(7, dim=1).values
    s = torch.sigmoid(y - ((top[:, 5] + top[:, 6]) / 2)[:, None])
    torch.testing.assert_close(z1.grad, s * (1 - s))


def test_top_k_without_noise_leaves_the_generator_alone_and_keeps_the_dtype() -> None:
    gen = torch.Generator().manual_seed(4)
    state = gen.get_state()
    z = torch.randn(2, 1, 4, 6).to(torch.bfloat16)
    a = top_k_attention(z, keep=0.25, temperature=1.0, training=True, noise_scale=0.0,
                        generator=gen)
    assert torch.equal(gen.get_state(), state)
    assert a.dtype == torch.bfloat16 and a.flatten(1).sum(1).tolist() == [6.0, 6.0]


def test_top_k_arguments_are_checked() -> None:
    z = torch.zeros(2, 5)
    for kw, match in (({"keep": 0.0}, "keep"), ({"keep": 1.01}, "keep"),
                      ({"keep": 0.5, "temperature": 0.0}, "temperature"),
                      ({"keep": 0.5, "noise_scale": -1.0}, "noise_scale")):
        with pytest.raises(ValueError, match=match):
            top_k_attention(z, **{"temperature": 1.0, "training": True, **kw})
    with pytest.raises(ValueError, match=r"\(B, \.\.\.\)"):
        top_k_attention(torch.zeros(5), keep=0.5, temperature=1.0, training=True)


def test_top_k_with_everything_kept_is_all_on_with_a_finite_gradient() -> None:
    z = torch.tensor([[-3.0, 0.0, 2.0, 2.0]], requires_grad=True)
    a = top_k_attention(z, keep=1.0, temperature=1.0, training=True, noise_scale=0.0)
    assert a.detach().tolist() == [[1.0, 1.0, 1.0, 1.0]]
    a.sum().backward()
    assert torch.isfinite(z.grad).all() and (z.grad > 0).all()
