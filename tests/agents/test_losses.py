"""Training losses: max-margin planning, detection targets, violations, reweighting, one step."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pad_sim.agents.boxes import anchor_boxes, decode_boxes
from pad_sim.agents.sanmp import SANMP
from pad_sim.cost_volume import waypoint_costs
from pad_sim.train.losses import (
    LossConfig,
    actor_distances,
    detection_losses,
    detection_targets,
    flags_and_distances,
    frame_detection_targets,
    lookup_costs,
    planning_loss,
    total_loss,
    vehicle_seg_targets,
    violation_flags,
    violations,
)
from tests.agents.conftest import TINY_GRID, tiny_config

T = 6


def _centre(r: int, c: int) -> tuple[float, float]:
    """Ego (x, y) of raster pixel (r, c)'s centre on the tiny grid."""
    x, y = TINY_GRID.to_ego(np.array([r + 0.5, c + 0.5]))
    return float(x), float(y)


def _traj(x: float, y: float) -> torch.Tensor:
    return torch.tensor([[x, y, 0.0]] * T, dtype=torch.float32)


def test_lookup_matches_numpy_cost_volume() -> None:
    g = torch.Generator().manual_seed(0)
    vol = torch.rand(2, T, 32, 32, generator=g)
    xy = torch.stack(
        [torch.rand(2, 9, T, generator=g) * 24 - 8, torch.rand(2, 9, T, generator=g) * 24 - 12], -1
    )  # some off the grid
    got = lookup_costs(vol, xy, TINY_GRID)
    for b in range(2):
        ref = waypoint_costs(vol[b].numpy(), xy[b].numpy(), TINY_GRID, out_of_grid_cost=None)
        np.testing.assert_allclose(got[b].numpy(), ref, rtol=1e-5, atol=1e-6)
    # a pixel centre reads that pixel exactly
    x, y = _centre(5, 17)
    pt = torch.tensor([x, y]).expand(1, 1, T, 2)
    torch.testing.assert_close(lookup_costs(vol[:1], pt, TINY_GRID)[0, 0], vol[0, :, 5, 17])


def test_planning_loss_zero_when_expert_cheaper_by_the_margin() -> None:
    ex, ey = _centre(10, 16)
    nx, ny = _centre(10, 22)  # 3 m to the right
    dist = math.hypot(ex - nx, ey - ny)
    viol = torch.full((1, 1, T), 0.5)
    vol = torch.zeros(1, T, 32, 32)
    vol[:, :, 10, 22] = dist + 0.5 + 0.25  # negative costs more than expert + margin
    args = (_traj(ex, ey)[None], _traj(nx, ny)[None, None], viol, TINY_GRID)
    assert float(planning_loss(vol, *args)) == 0.0
    vol[:, :, 10, 22] = 1.0  # now the margin is violated by dist + 0.5 - 1 per step
    assert float(planning_loss(vol, *args)) == pytest.approx(T * (dist + 0.5 - 1.0), rel=1e-5)
    vol[:, :, 10, 16] = 2.0  # expert costs more than the negative: margin 2 - 1 + dist + 0.5
    assert float(planning_loss(vol, *args)) == pytest.approx(T * (1.5 + dist), rel=1e-5)


def test_planning_loss_takes_the_worst_negative_and_its_gradient() -> None:
    ex, ey = _centre(10, 16)
    negs = torch.stack([_traj(*_centre(10, 18)), _traj(*_centre(4, 16))])[None]  # 1 m, 3 m
    vol = torch.zeros(1, T, 32, 32, requires_grad=True)
    loss = planning_loss(vol, _traj(ex, ey)[None], negs, torch.zeros(1, 2, T), TINY_GRID)
    assert float(loss.detach()) == pytest.approx(T * 3.0, rel=1e-5)  # the farther negative's margin
    loss.backward()
    g = vol.grad[0, 0]
    assert g[10, 16] == pytest.approx(1.0) and g[4, 16] == pytest.approx(-1.0)
    assert g[10, 18] == 0.0


def test_planning_loss_ignores_unknown_expert_steps() -> None:
    exp = _traj(*_centre(10, 16))
    exp[2:] = float("nan")
    neg = _traj(*_centre(10, 18))
    loss = planning_loss(
        torch.zeros(1, T, 32, 32), exp[None], neg[None, None], torch.zeros(1, 1, T), TINY_GRID
    )
    assert float(loss) == pytest.approx(2 * 1.0, rel=1e-5)


def _labels() -> dict:
    boxes = np.array(
        [
            [6.9, 2.9, 0.2, 4.8, 2.0],  # cell (2, 2) centre (7, 3); heading ~ 0
            [-1.0, -5.0, math.pi / 2 - 0.1, 4.5, 1.9],  # cell (6, 6), ~ pi/2 -> anchor 1
            [np.nan] * 5,
        ]
    )
    fut = np.stack(
        [
            np.array([[6.9 + t, 2.9, 0.2, 4.8, 2.0] for t in range(1, T + 1)]),
            np.full((T, 5), np.nan),
            np.full((T, 5), np.nan),
        ]
    )
    valid = np.array([[True] * 4 + [False] * 2, [False] * T, [False] * T])
    return {
        "actor_ids": np.arange(3),
        "actor_boxes": boxes,
        "actor_future_boxes": fut,
        "actor_future_valid": valid,
        "solid_lines": (),
        "lane_polygons": (),
    }


def test_detection_targets_known_answer() -> None:
    cfg = tiny_config()
    tg = frame_detection_targets(_labels(), cfg)
    cls, reg, valid = tg["cls_target"], tg["reg_target"], tg["reg_valid"]
    assert cls.shape == (2, 8, 8) and reg.shape == (2, T + 1, 6, 8, 8)
    assert cls[0, 2, 2] == 1.0  # the centre cell, anchor 0
    assert cls[1].sum() >= 1 and cls[1, 6, 6] == 1.0
    assert cls[:, 2, 2].tolist() == [1.0, 0.0]
    assert valid[0, :, 2, 2].tolist() == [True] * 5 + [False] * 2
    assert valid[1, :, 6, 6].tolist() == [True] + [False] * T
    anchors = torch.from_numpy(anchor_boxes(cfg))
    dec = decode_boxes(torch.from_numpy(reg[0, :5, :, 2, 2]).double(), anchors[0, 2, 2])
    np.testing.assert_allclose(dec[0].numpy(), _labels()["actor_boxes"][0], atol=1e-5)
    np.testing.assert_allclose(dec[1:].numpy(), _labels()["actor_future_boxes"][0, :4], atol=1e-5)
    assert not reg[~valid[:, :, None].repeat(6, 2)].any()
    batch = detection_targets([_labels(), _labels()], TINY_GRID, cfg)
    assert batch["cls_target"].shape == (2, 2, 8, 8) and batch["reg_valid"].dtype == torch.bool


def test_detection_reweighting_by_the_mask() -> None:
    cfg = tiny_config()
    tg = detection_targets([_labels()], TINY_GRID, cfg)
    g = torch.Generator().manual_seed(0)
    out = {
        "cls_logits": torch.randn(1, 2, 8, 8, generator=g),
        "reg": torch.randn(1, 2, T + 1, 6, 8, 8, generator=g),
    }
    lc = LossConfig()
    dense = detection_losses({**out, "mask": None}, tg, lc)
    on = detection_losses({**out, "mask": torch.ones(1, 1, 16, 16)}, tg, lc)
    off = detection_losses({**out, "mask": torch.zeros(1, 1, 16, 16)}, tg, lc)
    for d, a, z in zip(dense, on, off, strict=True):
        assert float(a) == pytest.approx(float(d))  # gamma1 + gamma0 = 1
        assert float(z) == pytest.approx(0.1 * float(d))  # gamma0 only


def test_violations_hand_built() -> None:
    straight = np.array([[4.0 * t, 0.0, 0.0] for t in range(1, T + 1)])
    left = np.array([[4.0 * t, min(1.0 * t, 4.0), 0.0] for t in range(1, T + 1)])
    ahead = np.array([[1.0 * t, 0.0, 0.0] for t in range(1, T + 1)])
    fut = np.array([[[20.0 + t, 0.0, 0.0, 4.5, 2.0] for t in range(1, T + 1)]])
    labels = {
        "actor_boxes": fut[:, 0],
        "actor_future_boxes": fut,
        "actor_future_valid": np.ones((1, T), bool),
        "solid_lines": (np.array([[-20.0, 2.5], [100.0, 2.5]]),),
        "lane_polygons": (np.array([[-20.0, -2.0], [100, -2], [100, 2.5], [-20, 2.5]]),),
    }
    f = violation_flags(np.stack([straight, left, ahead]), labels)
    # the ego (5 m x 2 m) at x = 4 t meets the actor at x = 20 + t only at t = 6 (24 vs 26)
    assert f["collision"][0].tolist() == [False] * 5 + [True]
    assert not f["collision"][2].any()
    # the left-drifting one (y = 1, 2, 3, 4, 4, 4): its box [y - 1, y + 1] straddles the solid
    # line y = 2.5 at t = 2, 3; from t = 4 it is wholly beyond it: off the drivable area instead
    assert f["lane"][1].tolist() == [False, True, True, False, False, False]
    assert not f["lane"][0].any()
    assert f["drivable"][1].tolist() == [False] + [True] * 5 and not f["drivable"][0].any()
    v = violations(np.stack([straight, left]), labels, LossConfig(violation_collision=5.0))
    assert v[0].tolist() == [0, 0, 0, 0, 0, 5.0] and v[1, 1] == 2.0


def test_actor_distances_hand_built_and_shared_with_the_flags() -> None:
    """The smallest centre distance per trajectory, bit for bit the norm's minimum (it is the
    root of the smallest squared distance); unknown actor steps never count; no actor: inf.
    flags_and_distances gives violation_flags' flags and these distances from one pass."""
    rng = np.random.default_rng(3)
    trajs = rng.normal(0.0, 10.0, (50, T, 3))
    fut = np.concatenate([rng.normal(0.0, 10.0, (7, T, 2)), np.zeros((7, T, 1)),
                          np.full((7, T, 1), 4.5), np.full((7, T, 1), 2.0)], -1)
    valid = rng.random((7, T)) > 0.3
    fut[~valid] = np.nan  # unknown steps may be anything
    labels = {"actor_future_boxes": fut, "actor_future_valid": valid}
    d = np.linalg.norm(trajs[:, None, :, :2] - np.where(valid[..., None], fut, 0.0)[None, ..., :2],
                       axis=-1)
    want = np.where(valid[None], d, np.inf).min((1, 2))
    assert np.array_equal(actor_distances(trajs, labels), want)
    # the squared distances, term by term, equal the summed squares of the difference bit for bit
    from pad_sim.train.losses import _actor_centre_d2

    f, ok, d2 = _actor_centre_d2(trajs, labels)
    assert np.array_equal(ok, valid)
    assert np.array_equal(d2, ((trajs[:, None, :, :2] - f[None, ..., :2]) ** 2).sum(-1))
    flags, near = flags_and_distances(trajs, labels)
    assert np.array_equal(near, want)
    for key, value in violation_flags(trajs, labels).items():
        assert np.array_equal(flags[key], value), key
    # one trajectory, one actor 3-4-5 m away at the last step only
    one = np.zeros((1, T, 3))
    box = np.zeros((1, T, 5))
    box[0, -1] = (3.0, 4.0, 0.0, 4.5, 2.0)
    only_last = np.zeros((1, T), bool)
    only_last[0, -1] = True
    assert actor_distances(one, {"actor_future_boxes": box,
                                 "actor_future_valid": only_last}).tolist() == [5.0]
    assert actor_distances(one, {"actor_future_boxes": box,
                                 "actor_future_valid": np.zeros((1, T), bool)}).tolist() == [np.inf]
    assert actor_distances(one, {}).tolist() == [np.inf]


def test_vehicle_seg_targets() -> None:
    occ = vehicle_seg_targets({"actor_boxes": np.array([[7.0, 3.0, 0.0, 4.0, 2.0]])}, TINY_GRID)
    assert occ.shape == (1, 16, 16)
    # 1 m cells, centres x = 11.5 - r, y = 7.5 - c: x in [5, 9] -> rows 3..6, y in [2, 4] -> c 4, 5
    assert occ.sum() == 8 and occ[0, 3:7, 4:6].all()


def _batch(cfg, b: int = 2) -> dict:
    rng = np.random.default_rng(0)
    labels = _labels()
    tg = detection_targets([labels] * b, cfg.grid, cfg)
    expert = np.array([[2.0 * t, 0.0, 0.0] for t in range(1, T + 1)])
    negs = np.stack([expert + [0, dy, 0] for dy in (-3.0, -1.0, 1.0, 3.0)])
    negs = negs + rng.normal(0, 0.3, negs.shape) * [1, 1, 0]
    return {
        **tg,
        "expert": torch.tensor(np.stack([expert] * b), dtype=torch.float32),
        "negatives": torch.tensor(np.stack([negs] * b), dtype=torch.float32),
        "violations": torch.tensor(np.stack([violations(negs, labels)] * b), dtype=torch.float32),
    }


@pytest.mark.parametrize("mask", ["learned", "none", "proximity"])
def test_one_optimizer_step_lowers_the_loss(mask: str) -> None:
    torch.manual_seed(0)
    cfg = tiny_config(mask=mask)
    model = SANMP(config=cfg).train()
    batch = _batch(cfg)
    x = torch.rand(2, 7, 32, 32, generator=torch.Generator().manual_seed(1))
    lc = LossConfig(lambda_plan=0.05)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=lc.weight_decay)

    def loss_now() -> tuple[torch.Tensor, dict]:
        model.generator = torch.Generator().manual_seed(2)  # same Gumbel noise each time
        return total_loss(model(x), batch, lc, grid=cfg.grid)

    loss0, parts = loss_now()
    assert set(parts) == {"plan", "cls", "reg", "attention", "sparsity"}
    assert all(torch.isfinite(v) for v in parts.values())
    opt.zero_grad()
    loss0.backward()
    opt.step()
    loss1, _ = loss_now()
    assert float(loss1.detach()) < float(loss0.detach())


def test_attention_loss_only_for_learned_masks() -> None:
    cfg = tiny_config()
    model = SANMP(config=cfg).train()
    out = model(torch.rand(2, 7, 32, 32))
    _, parts = total_loss(out, _batch(cfg), LossConfig(), grid=cfg.grid)
    assert float(parts["attention"]) == pytest.approx(float(out["mask"].detach().mean()))
    assert float(parts["sparsity"]) == pytest.approx(1 - float(out["mask"].detach().mean()))
    cfg_d = tiny_config(mask="road")
    out = SANMP(config=cfg_d)(torch.rand(2, 7, 32, 32))
    _, parts = total_loss(out, _batch(cfg_d), LossConfig(), grid=cfg_d.grid)
    assert float(parts["attention"]) == 0.0


@pytest.mark.parametrize("share", [0.03, 0.2])
def test_attention_target_pushes_only_above_its_share(share: float) -> None:
    """L_A = max(0, mean(A) - target): the paper's push off above the target, none below it."""
    from pad_sim.train.losses import sparsity_term

    plain, target = LossConfig(), LossConfig(attention_target=0.05)
    a = torch.tensor(share, requires_grad=True)
    want = max(0.0, share - 0.05)
    got = sparsity_term(a, target)
    assert float(got) == pytest.approx(want)
    (g,) = torch.autograd.grad(got, a)
    assert float(g) == (1.0 if share > 0.05 else 0.0)
    assert sparsity_term(a, plain) is a  # the paper's mean, unchanged
    # through the model: with every cell off the target's term is 0, the paper's term is not
    cfg = tiny_config(attention_init_logit=-20.0)
    out = SANMP(config=cfg).train()(torch.rand(2, 7, 32, 32))
    batch = _batch(cfg)
    loss_t, _ = total_loss(out, batch, LossConfig(attention_target=0.05, lambda_attention=7.0),
                           grid=cfg.grid)
    loss_0, _ = total_loss(out, batch, LossConfig(attention_target=0.05, lambda_attention=0.0),
                           grid=cfg.grid)
    assert float(out["mask"].mean()) == 0.0 and float(loss_t) == pytest.approx(float(loss_0))
    with pytest.raises(ValueError, match="attention_target must be in"):
        LossConfig(attention_target=1.0)


@pytest.mark.parametrize("share", [0.0, 0.03, 0.2])
def test_a_two_sided_target_pushes_back_on_below_its_share(share: float) -> None:
    """L_A = |mean(A) - target|: off above the target as the one-sided term does, on below it;
    through the model, an empty mask gets a push on at every cell (negative logit gradients)."""
    from pad_sim.train.losses import sparsity_term

    cfg_l = LossConfig(attention_target=0.05, attention_two_sided=True)
    a = torch.tensor(share, requires_grad=True)
    got = sparsity_term(a, cfg_l)
    assert float(got) == pytest.approx(abs(share - 0.05))
    (g,) = torch.autograd.grad(got, a)
    assert float(g) == (1.0 if share > 0.05 else -1.0)
    one_sided = sparsity_term(a, LossConfig(attention_target=0.05))
    if share > 0.05:
        assert float(one_sided) == pytest.approx(float(got))
    cfg = tiny_config(attention_init_logit=-8.0)
    model = SANMP(config=cfg).train()
    out = model(torch.rand(2, 7, 32, 32))
    logits = out["attention_logits"]
    term = sparsity_term(out["mask"].float().mean(), cfg_l)
    (grad,) = torch.autograd.grad(term, logits)
    assert float(out["mask"].mean()) < 0.05 and (grad < 0).all()
    with pytest.raises(ValueError, match="two_sided needs an attention_target"):
        LossConfig(attention_two_sided=True)
    with pytest.raises(ValueError, match="two_sided must be a bool"):
        LossConfig(attention_target=0.05, attention_two_sided=1)


def test_config_and_input_validation() -> None:
    with pytest.raises(ValueError, match="lambda_plan"):
        LossConfig(lambda_plan=-1.0)
    with pytest.raises(ValueError, match="lacks"):
        total_loss({}, {"expert": None}, LossConfig(), grid=TINY_GRID)
    with pytest.raises(ValueError, match="shapes"):
        planning_loss(
            torch.zeros(1, T, 32, 32),
            torch.zeros(1, T, 3),
            torch.zeros(1, 2, T, 3),
            torch.zeros(1, 3, T),
            TINY_GRID,
        )


def test_occupancy_loss_is_the_pixel_cross_entropy_and_needs_the_header() -> None:
    from pad_sim.train.losses import occupancy_loss

    cells = torch.zeros(2, T, 4, 4, dtype=torch.bool)
    cells[0, 1, 2, 2] = cells[1, 5, 0, 3] = True
    # logit 0 everywhere: log 2 per pixel, whatever the targets
    assert occupancy_loss(torch.zeros(cells.shape), cells).item() == pytest.approx(math.log(2))
    # sure and right: ~0; sure and wrong at the two actor pixels: 20 nats each, averaged
    right = torch.where(cells, 20.0, -20.0)
    assert occupancy_loss(right, cells).item() == pytest.approx(0.0, abs=1e-6)
    wrong = torch.full(cells.shape, -20.0)
    assert occupancy_loss(wrong, cells).item() == pytest.approx(2 * 20.0 / cells.numel(), rel=1e-4)
    # the positive pixels weighted 3x: their term triples, the negatives' (~0 here) stays
    assert occupancy_loss(wrong, cells, pos_weight=3.0).item() == pytest.approx(
        3 * 2 * 20.0 / cells.numel(), rel=1e-4)
    with pytest.raises(ValueError, match="do not fit"):
        occupancy_loss(torch.zeros(2, T, 4, 5), cells)
    # in total_loss: off by default; on, it needs the header's logits and the actors' cells
    torch.manual_seed(0)
    cfg = tiny_config(mask="none", occupancy_head=True)
    model = SANMP(config=cfg).train()
    out = model(torch.rand(2, 7, 32, 32))
    assert out["occupancy_logits"].shape == (2, T, 32, 32)
    batch = _batch(cfg)
    batch["actor_cells"] = torch.zeros(2, T, 32, 32, dtype=torch.bool)
    batch["actor_cells"][:, :, 10:14, 10:12] = True
    _, parts = total_loss(out, batch, LossConfig(), grid=cfg.grid)
    assert "occupancy" not in parts
    loss, parts = total_loss(out, batch, LossConfig(lambda_occupancy=2.0), grid=cfg.grid)
    want = occupancy_loss(out["occupancy_logits"], batch["actor_cells"])
    assert parts["occupancy"].item() == pytest.approx(want.item())
    base, _ = total_loss(out, batch, LossConfig(), grid=cfg.grid)
    assert (loss - base).item() == pytest.approx(2.0 * want.item(), rel=1e-5)
    plain = tiny_config(mask="none")
    with pytest.raises(ValueError, match="occupancy_head"):
        total_loss(SANMP(config=plain)(torch.rand(2, 7, 32, 32)), batch,
                   LossConfig(lambda_occupancy=1.0), grid=plain.grid)
    del batch["actor_cells"]
    with pytest.raises(ValueError, match="actor_cells"):
        total_loss(out, batch, LossConfig(lambda_occupancy=1.0), grid=cfg.grid)
