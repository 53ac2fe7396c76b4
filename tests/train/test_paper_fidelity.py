"""Issue 14.3-4, the loss side: the gradient through A in the attention-reweighted detection loss
(paper eqs. 15-16) and hard negatives in every frame's max-margin planning loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pad_sim.agents.attention import gumbel_sigmoid
from pad_sim.agents.model_config import ModelConfig
from pad_sim.agents.sanmp import SANMP
from pad_sim.config import from_mapping
from pad_sim.grid import GridSpec
from pad_sim.train.dataset import frame_negatives, sample_negatives
from pad_sim.train.losses import (
    LossConfig,
    NegativeKind,
    choose_negatives,
    detection_losses,
    detection_targets,
    planning_loss,
    planning_margins,
    violation_flags,
    violations,
)

T = 6
GRID = GridSpec(x_min_m=-4.0, x_max_m=12.0, y_half_m=8.0, resolution_m=0.5)  # 32 x 32


def _config(**kw) -> ModelConfig:
    base = dict(in_channels=7, grid=GRID, width=8, branch_width=4, depth=1, feature_width=8,
                head_width=8, attention_width=4, plan_ego=False)
    return ModelConfig(**{**base, **kw})


def _labels() -> dict:
    """One actor 6 m ahead of the ego on the tiny grid, moving at 2 m/s."""
    fut = np.array([[[6.0 + 1.0 * k, 0.0, 0.0, 4.5, 2.0] for k in range(1, T + 1)]])
    return {"actor_boxes": np.array([[6.0, 0.0, 0.0, 4.5, 2.0]]), "actor_future_boxes": fut,
            "actor_future_valid": np.ones((1, T), bool)}


# ----------------------------------------------------------------------------- gradient through A


def test_the_paper_default_lets_the_reweighting_gradient_reach_the_attention_logits():
    """gamma1 * sum A_ij L_ij + gamma0 * sum L_ij with A the straight-through mask of logits z:
    d/dz of the first sum is gamma1 L_ij sigmoid'(z) / (positives) at one child of each 2x2
    window (max pooling); with detach_reweight=True it is 0. The loss value is the same."""
    assert LossConfig().detach_reweight is False
    cfg = _config()
    targets = detection_targets([_labels()], GRID, cfg)
    g = torch.Generator().manual_seed(0)
    cls_logits = torch.randn(1, 2, 8, 8, generator=g)
    reg = torch.randn(1, 2, T + 1, 6, 8, 8, generator=g)
    values, grads = [], []
    for detach in (False, True):
        z = torch.full((1, 1, 16, 16), 0.5, requires_grad=True)
        mask = gumbel_sigmoid(z, temperature=1.0, training=True, noise_scale=0.0)  # all 1
        assert mask.detach().eq(1).all()
        lc = LossConfig(detach_reweight=detach)
        l_cls, _ = detection_losses({"cls_logits": cls_logits, "reg": reg, "mask": mask},
                                    targets, lc)
        values.append(float(l_cls.detach()))
        if l_cls.requires_grad:
            l_cls.backward()
        grads.append(torch.zeros_like(z) if z.grad is None else z.grad)
    per_cell = F.binary_cross_entropy_with_logits(cls_logits, targets["cls_target"],
                                                  reduction="none").sum(1)  # (1, 8, 8)
    s = 1 / (1 + math.exp(-0.5))
    norm = max(float(targets["cls_target"].sum()), 1.0)
    want = LossConfig().gamma1 * s * (1 - s) * float(per_cell.sum()) / norm
    assert float(grads[0].sum()) == pytest.approx(want, rel=1e-5)
    assert int((grads[0] != 0).sum()) == 64  # one child of each of the 8 x 8 windows
    assert float(grads[1].abs().sum()) == 0.0
    assert values[0] == pytest.approx(values[1], rel=0, abs=0)


def test_on_the_sa_nmp_the_reweighted_term_alone_moves_the_attention_logits_only_undetached():
    """Through a real SA-NMP forward: with the detection outputs detached, what reaches the
    attention logits comes from A in the reweighting only."""
    cfg = _config(mask="learned")
    torch.manual_seed(0)
    model = SANMP(config=cfg).train()
    model.generator = torch.Generator().manual_seed(1)
    x = torch.rand(1, 7, 32, 32, generator=torch.Generator().manual_seed(2))
    out = model(x)
    logits = out["attention_logits"]
    logits.retain_grad()
    outs = {"cls_logits": out["cls_logits"].detach(), "reg": out["reg"].detach(),
            "mask": out["mask"]}
    targets = detection_targets([_labels()], GRID, cfg)
    l_cls, l_reg = detection_losses(outs, targets, LossConfig(detach_reweight=False))
    (l_cls + l_reg).backward(retain_graph=True)
    assert float(logits.grad.abs().sum()) > 0
    logits.grad = None
    l_cls, l_reg = detection_losses(outs, targets, LossConfig(detach_reweight=True))
    assert not (l_cls + l_reg).requires_grad  # nothing left that could move the logits


def test_detach_reweight_is_a_measured_option():
    assert from_mapping(LossConfig, {"detach_reweight": True}).detach_reweight is True
    with pytest.raises(ValueError, match="detach_reweight"):
        LossConfig(detach_reweight=1)


# ----------------------------------------------------------------------------- hard negatives


def _car_ahead() -> tuple[dict, dict]:
    """A straight 3-lane road (lanes at y = 0, 4, 8 m, solid edges), the ego at 15 m/s in lane
    0 and a car 22 m ahead in the same lane at 10 m/s: a candidate that keeps its speed hits it
    by 3 s, one that brakes does not."""
    steps = 0.5 * np.arange(1, T + 1)
    fut = np.array([[[22.0 + 10.0 * t, 0.0, 0.0, 4.5, 2.0] for t in steps]])
    labels = {
        "actor_boxes": np.array([[22.0, 0.0, 0.0, 4.5, 2.0]]),
        "actor_future_boxes": fut,
        "actor_future_valid": np.ones((1, T), bool),
        "solid_lines": (np.array([[-50.0, -2.0], [200.0, -2.0]]),
                        np.array([[-50.0, 10.0], [200.0, 10.0]])),
        "lane_polygons": tuple(np.array([[-50.0, y - 2], [200.0, y - 2], [200.0, y + 2],
                                         [-50.0, y + 2]]) for y in (0.0, 4.0, 8.0)),
    }
    return {"ego_speed_mps": 15.0, "ego_curvature_1pm": 0.0}, labels


@pytest.mark.parametrize("share", [0.25, 0.5])
def test_a_car_ahead_puts_colliding_candidates_among_the_negatives_at_the_share(share):
    info, labels = _car_ahead()
    n, seed = 16, (0, 2)
    old = violation_flags(sample_negatives(info, n, seed), labels)["collision"].any(1)
    assert old.sum() < 4  # the sampler's own first 16 almost never hit the car (this seed: 0)
    cfg = LossConfig(hard_negative_share=share)
    neg = frame_negatives(info, labels, n, seed, cfg)
    assert neg["negatives"].shape == (n, T, 3) and neg["kind"].shape == (n,)
    flags = violation_flags(neg["negatives"], labels, cfg)  # recomputed on the chosen ones
    hit = flags["collision"].any(1)
    quota = math.ceil(share * n)
    pool = violation_flags(sample_negatives(info, 4 * n, seed), labels)["collision"].any(1)
    # colliding ones first, as many as the pool of 64 has (6 here), then off-road ones
    assert (neg["kind"] == NegativeKind.COLLISION).sum() == min(quota, pool.sum())
    assert hit.sum() >= min(quota, pool.sum()) and hit.sum() >= 4
    assert (hit | flags["drivable"].any(1)).sum() >= quota
    assert hit[neg["kind"] == NegativeKind.COLLISION].all()
    assert flags["drivable"].any(1)[neg["kind"] == NegativeKind.OFF_ROAD].all()
    np.testing.assert_array_equal(neg["violations"], violations(neg["negatives"], labels, cfg))
    again = frame_negatives(info, labels, n, seed, cfg)  # deterministic for a seed
    np.testing.assert_array_equal(again["negatives"], neg["negatives"])


def test_the_margin_term_is_computed_on_the_hard_negatives():
    """With a zero cost volume every negative's margin is sum_t ||p_t - p_t^i|| + v_t^i, so a
    colliding negative carries violation_collision at each step it overlaps the car, and the
    loss is the largest margin."""
    info, labels = _car_ahead()
    cfg = LossConfig(hard_negative_share=0.5)
    neg = frame_negatives(info, labels, 16, (0, 2), cfg)
    steps = 0.5 * np.arange(1, T + 1)
    expert = np.stack([15.0 * steps - 1.0 * steps**2, 0 * steps, 0 * steps], -1)  # braking
    grid = GridSpec()
    cv = torch.zeros(1, T, *grid.shape)
    args = (cv, torch.tensor(expert[None], dtype=torch.float32),
            torch.from_numpy(neg["negatives"][None]).float(),
            torch.from_numpy(neg["violations"][None]).float(), grid)
    margins = planning_margins(*args)[0].numpy()
    dist = np.linalg.norm(neg["negatives"][..., :2] - expert[None, :, :2], axis=-1)
    np.testing.assert_allclose(margins, (dist + neg["violations"]).sum(-1), rtol=1e-5)
    hard = neg["kind"] == NegativeKind.COLLISION
    coll = violation_flags(neg["negatives"], labels, cfg)["collision"]
    assert (neg["violations"][hard] >= cfg.violation_collision * coll[hard]).all()
    assert (coll[hard].sum(1) > 0).all()
    assert float(planning_loss(*args)) == pytest.approx(float(margins.max()), rel=1e-6)


def test_choose_negatives_tiers_known_counts():
    """Pool of 20: rows 0-2 collide, 3-9 leave the road, 10-12 pass near an actor. n = 8 with
    hard share 0.5 -> the 3 colliding and 1 off-road, near share 0.25 -> 2 near, 2 random."""
    p, t = 20, T
    flags = {k: np.zeros((p, t), bool) for k in ("lane", "drivable", "collision")}
    flags["collision"][0:3, 4] = True
    flags["drivable"][3:10, 2] = True
    near = np.full(p, 50.0)
    near[10:13] = 2.0
    near[0:3] = 0.5
    cfg = LossConfig(hard_negative_share=0.5, near_actor_share=0.25)
    idx, kind = choose_negatives(flags, near, 8, cfg, np.random.default_rng(0))
    assert len(set(idx.tolist())) == 8
    assert np.bincount(kind, minlength=4).tolist() == [2, 3, 1, 2]
    assert set(idx[kind == NegativeKind.COLLISION].tolist()) == {0, 1, 2}
    assert set(idx[kind == NegativeKind.OFF_ROAD].tolist()) <= set(range(3, 10))
    assert set(idx[kind == NegativeKind.NEAR_ACTOR].tolist()) <= {10, 11, 12}
    # no hard candidate in the pool: the quota is filled from the rest
    empty = {k: np.zeros((p, t), bool) for k in flags}
    idx, kind = choose_negatives(empty, np.full(p, np.inf), 8, cfg, np.random.default_rng(0))
    assert len(set(idx.tolist())) == 8 and (kind == NegativeKind.RANDOM).all()
    with pytest.raises(ValueError, match="pool of 5"):
        choose_negatives(empty, np.full(5, np.inf), 8, cfg, np.random.default_rng(0))


def test_without_hard_negatives_the_negatives_are_the_old_ones():
    info, labels = _car_ahead()
    cfg = LossConfig(negative_pool_factor=1, hard_negative_share=0.0, near_actor_share=0.0)
    neg = frame_negatives(info, labels, 16, (3, 9), cfg)
    old = sample_negatives(info, 16, (3, 9))
    np.testing.assert_array_equal(neg["negatives"], old)
    np.testing.assert_array_equal(neg["violations"], violations(old, labels, cfg))


def test_hard_negative_config_is_checked_by_name():
    for kw, name in (({"hard_negative_share": 1.5}, "hard_negative_share"),
                     ({"near_actor_share": -0.1}, "near_actor_share"),
                     ({"hard_negative_share": 0.6, "near_actor_share": 0.6}, "near_actor_share"),
                     ({"negative_pool_factor": 0}, "negative_pool_factor"),
                     ({"near_actor_m": 0.0}, "near_actor_m")):
        with pytest.raises(ValueError, match=name):
            LossConfig(**kw)


# ----------------------------------------------------------------------------- new-model defaults


def test_new_training_pools_the_scene_under_the_mask_unless_told(tiny_logs):
    from types import SimpleNamespace

    from pad_sim.train.dataset import raster_spec, split_logs
    from pad_sim.train.tasks import model_config_for

    paths, _ = split_logs(tiny_logs, 5)
    spec = raster_spec(paths)
    new = model_config_for(SimpleNamespace(agent="sa-nmp", model=()), spec)
    assert new.plan_scene_pool == "mask"
    old = model_config_for(SimpleNamespace(agent="sa-nmp", model=('plan_scene_pool="all"',)),
                           spec)
    assert old.plan_scene_pool == "all"
