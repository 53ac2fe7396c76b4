"""Issue 30 item 2: the mask diagnostics of every training run. Known answers for the coverage
measures on hand-built masks and paths, for the gradient statistics and for the per-term split of
the gradient on the mask logits; a tiny sa-nmp training run writes the new keys to train.jsonl
and TensorBoard, equal to the coverage computed directly from its checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from train_fixtures import TINY_LOSS, TINY_MODEL

from pad_sim import mask_coverage as mc
from pad_sim.agents.attention import tile_values
from pad_sim.config import REPO_ROOT
from pad_sim.grid import GridSpec
from pad_sim.train import losses, tasks

# 16 x 8 pixels of 0.5 m -> a mask of 8 x 4 cells of 1 m; cell centres x = 5.5 - i (i = 0..7),
# y = 1.5 - j (j = 0..3)
GRID = GridSpec(x_min_m=-2.0, x_max_m=6.0, y_half_m=2.0, resolution_m=0.5)
SHAPE = (8, 4)
XS = 5.5 - np.arange(8)
YS = 1.5 - np.arange(4)


def cells(pairs) -> np.ndarray:
    """A bool (8, 4) mask with the cells whose centres are the given (x, y)."""
    out = np.zeros(SHAPE, bool)
    for x, y in pairs:
        out[int(np.argmin(abs(XS - x))), int(np.argmin(abs(YS - y)))] = True
    return out


def test_cell_centres_are_the_centres_of_2x2_pixel_blocks():
    c = mc.mask_cell_centres(GRID, SHAPE)
    assert c.shape == (8, 4, 2)
    np.testing.assert_allclose(c[:, 0, 0], XS)
    np.testing.assert_allclose(c[0, :, 1], YS)
    np.testing.assert_allclose(c[3, 2], [2.5, -0.5])


def test_path_corridor_of_a_straight_path():
    c = mc.mask_cell_centres(GRID, SHAPE)
    path = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])  # with the origin: (0, 0) -> (3, 0)
    got = mc.path_corridor(path, c)
    # alongside the segment every y (|y| <= 1.5, inclusive); past its ends only |y| = 0.5
    # (hypot(0.5, 0.5) = 0.71; hypot(0.5, 1.5) = 1.58 and hypot(1.5, 0.5) = 1.58 are outside)
    want = cells([(x, y) for x in (0.5, 1.5, 2.5) for y in YS]
                 + [(x, y) for x in (3.5, -0.5) for y in (0.5, -0.5)])
    np.testing.assert_array_equal(got, want)
    assert got.sum() == 16
    far = mc.path_corridor(path, c, min_range_m=2.0)
    want_far = cells([(2.5, y) for y in YS] + [(1.5, 1.5), (1.5, -1.5), (3.5, 0.5), (3.5, -0.5)])
    np.testing.assert_array_equal(far, want_far)
    # a non-finite waypoint is dropped; a 0.6 m corridor keeps the two centre columns alongside
    # the segment only (past its ends the nearest centres are 0.71 m away)
    nan_path = np.array([[1.0, 0.0], [np.nan, np.nan], [3.0, 0.0]])
    np.testing.assert_array_equal(mc.path_corridor(nan_path, c), want)
    narrow = mc.path_corridor(path, c, radius_m=0.6)
    np.testing.assert_array_equal(narrow, cells([(x, y) for x in (2.5, 1.5, 0.5)
                                                 for y in (0.5, -0.5)]))


def test_path_corridor_of_a_turn_follows_the_second_segment():
    c = mc.mask_cell_centres(GRID, SHAPE)
    # (0, 0) -> (2, 0) -> (2, 1.5): cells near the second leg, e.g. (2.5, 1.5) at 0.5 m
    got = mc.path_corridor(np.array([[2.0, 0.0], [2.0, 1.5]]), c, radius_m=0.75)
    want = cells([(0.5, 0.5), (0.5, -0.5), (1.5, 0.5), (1.5, -0.5), (1.5, 1.5), (2.5, 0.5),
                  (2.5, -0.5), (2.5, 1.5), (-0.5, 0.5), (-0.5, -0.5)])
    np.testing.assert_array_equal(got, want)


def test_box_region_heading_and_invalid_rows():
    c = mc.mask_cell_centres(GRID, SHAPE)
    along_x = mc.box_region(np.array([[2.0, 0.0, 0.0, 3.2, 1.2]]), c)
    np.testing.assert_array_equal(along_x, cells([(x, y) for x in (0.5, 1.5, 2.5, 3.5)
                                                  for y in (0.5, -0.5)]))
    along_y = mc.box_region(np.array([[2.0, 0.0, np.pi / 2, 3.2, 1.2],
                                         [np.nan, 0.0, 0.0, 4.0, 2.0]]), c)
    np.testing.assert_array_equal(along_y, cells([(x, y) for x in (1.5, 2.5) for y in YS]))
    assert not mc.box_region(np.zeros((0, 5)), c).any()


def _labels():
    return {
        "expert_future": np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]]),
        "actor_boxes": np.array([[2.0, 0.0, 0.0, 3.2, 1.2]]),
        "actor_future_boxes": np.array([[[4.5, 1.5, 0.0, 0.8, 0.8], [5.5, 1.5, 0.0, 0.8, 0.8],
                                         [-1.5, -1.5, 0.0, 0.8, 0.8]]]),
        "actor_future_valid": np.array([[True, True, False]]),
    }


def test_coverage_regions_of_labels():
    r = mc.coverage_regions(_labels(), GRID, SHAPE)
    assert r.corridor.sum() == 16
    # beyond 10 m: nothing on this 8 m grid
    assert not r.corridor_far.any()
    assert r.actors_now.sum() == 8
    # the future boxes of the valid steps only (the third, at (-1.5, -1.5), is not known)
    np.testing.assert_array_equal(r.actors_future, cells([(4.5, 1.5), (5.5, 1.5)]))


def test_mask_coverage_pools_cells_over_frames():
    r = mc.coverage_regions(_labels(), GRID, SHAPE)
    keep = np.zeros(SHAPE)
    keep[:, 1:3] = 1.0  # the two centre columns, y = +-0.5: half the cells
    got = mc.mask_coverage([keep], [r])
    # corridor: 3 rows x 2 + the 4 end cells = 10 of 16; current box: all 8 kept; future: 0 of 2
    assert got == {"mask_corridor": 10 / 16, "mask_actors_now": 1.0, "mask_actors_future": 0.0,
                   "mask_sparsity": 0.5}
    assert "mask_corridor_far" not in got  # no such cell in any frame
    both = mc.mask_coverage([keep, np.zeros(SHAPE)], [r, r])
    assert both["mask_corridor"] == 10 / 32 and both["mask_sparsity"] == 0.75
    with pytest.raises(ValueError, match="2 masks for 1 frames"):
        mc.mask_coverage([keep, keep], [r])


def test_gradient_stats_known_answers():
    assert losses.gradient_stats(torch.tensor([[1.0, -2.0], [0.0, 2.0]])) == (3.0,
                                                                               pytest.approx(1 / 3))
    assert losses.gradient_stats(torch.zeros(3)) == (0.0, 0.0)
    assert losses.gradient_stats(-torch.ones(4)) == (2.0, -1.0)


def _tiny_task_and_batch(tiny_logs, tmp_path, agent="sa-nmp", model=()):
    from pad_sim.train.dataset import FrameDataset, collate, raster_spec, split_logs
    from pad_sim.train.loop import TrainArgs

    args = TrainArgs(agent=agent, logs=str(tiny_logs), out=str(tmp_path / "run"), steps=1,
                     batch_size=2, workers=0, val_every_nth_seed=5, model=TINY_MODEL + model,
                     loss=TINY_LOSS)
    paths, _ = split_logs(tiny_logs, 5)
    torch.manual_seed(0)
    task = tasks.build_task(args, raster_spec(paths))
    ds = FrameDataset(paths, num_negatives=8, seed=0, targets=task.targets,
                      loss_config=task.loss_config)
    return task, collate([ds[i] for i in (1, 9, 14)])


def test_straight_through_outputs_equal_the_eval_forward(tiny_logs, tmp_path):
    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path)
    model = task.model.eval()
    with torch.no_grad():
        model.attention.out.bias.zero_()  # logits of either sign: part of the cells on
        want = model(batch["raster"], ego_state=batch["ego_state"])
    got = tasks.straight_through_outputs(model, batch["raster"], batch["ego_state"])
    assert got["attention_logits"].requires_grad and got["attention_logits"].is_leaf
    assert 0 < float(got["mask"].detach().mean()) < 1
    for key in ("mask", "cost_volume", "cls_logits", "reg"):
        torch.testing.assert_close(got[key], want[key].float(), rtol=0, atol=0)


@pytest.mark.parametrize("tile", ["1", "4"])
def test_a_top_k_masks_straight_through_outputs_equal_the_eval_forward(tiny_logs, tmp_path, tile):
    """attention_keep: the leaf's forward is the eval top-k mask (the same outputs as model()),
    and a logit's gradient is the relaxation at the frame's boundary, not at 0."""
    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path,
                                       model=("attention_keep=0.1", f"attention_tile={tile}"))
    model = task.model.eval()
    with torch.no_grad():
        model.attention.out.bias.fill_(-30.0)  # every logit far below 0: a threshold mask is empty
        want = model(batch["raster"], ego_state=batch["ego_state"])
    got = tasks.straight_through_outputs(model, batch["raster"], batch["ego_state"])
    assert 0 < float(got["mask"].detach().mean()) < 1
    for key in ("mask", "attention_logits", "cost_volume", "cls_logits", "reg"):
        torch.testing.assert_close(got[key].detach(), want[key].float(), rtol=0, atol=0)
    (g,) = torch.autograd.grad(got["cost_volume"].mean(), got["tile_logits"])
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    # a probe at another budget: keep=1.0 switches every decision on, the logits unchanged
    every = tasks.straight_through_outputs(model, batch["raster"], batch["ego_state"], keep=1.0)
    assert float(every["mask"].detach().min()) == 1.0
    assert every["mask_values"] is not None and every["mask_values"].requires_grad
    torch.testing.assert_close(every["attention_logits"].detach(), want["attention_logits"].float())
    stats = tasks.mask_logit_gradients(model, batch, task.loss_config, keep=1.0)
    # the sparsity term's gradient on A is the same on every cell: it moves nothing anywhere
    assert stats["mask_value_corridor_sparsity"] == 0.0
    assert all(np.isfinite(v) for v in stats.values())


def test_a_threshold_mask_has_no_budget_to_probe(tiny_logs, tmp_path):
    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path)
    with pytest.raises(ValueError, match="keep needs a top-k mask"):
        tasks.straight_through_outputs(task.model.eval(), batch["raster"], batch["ego_state"],
                                       keep=1.0)


def test_a_tile_masks_gradients_are_on_its_tile_logits(tiny_logs, tmp_path):
    """attention_tile=4: the outputs are the eval forward's, the leaf holds one logit per 4 x 4
    tile, and the sparsity term's push on a tile is its 16 cells' (16 lambda_A / N s (1 - s) / K,
    N the cells)."""
    import dataclasses

    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path, model=("attention_tile=4",))
    model = task.model.eval()
    with torch.no_grad():
        model.attention.out.bias.zero_()
        want = model(batch["raster"], ego_state=batch["ego_state"])
    got = tasks.straight_through_outputs(model, batch["raster"], batch["ego_state"])
    zt = got["tile_logits"]
    assert zt.is_leaf and zt.shape[-2:] == (got["mask"].shape[-2] // 4, got["mask"].shape[-1] // 4)
    for key in ("mask", "attention_logits", "cost_volume", "cls_logits", "reg"):
        torch.testing.assert_close(got[key].detach(), want[key].float(), rtol=0, atol=0)
    cfg = dataclasses.replace(task.loss_config, lambda_attention=0.7)
    terms = losses.mask_loss_terms(got, batch, cfg, grid=task.model_config.grid)
    (g,) = torch.autograd.grad(terms["sparsity"], zt)
    s = torch.sigmoid(zt.detach() / task.model_config.temperature)
    n_cells = got["mask"].numel()
    torch.testing.assert_close(g, 16 * 0.7 / n_cells * s * (1 - s) / task.model_config.temperature,
                               rtol=1e-5, atol=1e-12)
    stats = tasks.mask_logit_gradients(model, batch, cfg)
    assert stats["mask_grad_sparsity"] == pytest.approx(float(torch.linalg.vector_norm(g)),
                                                        rel=1e-5)


def test_the_terms_split_the_gradient_on_the_logits(tiny_logs, tmp_path):
    """cls + reg + reweight has the gradient of the reweighted detection losses (gradient through
    A on); the sparsity term's gradient is lambda_A / N * s (1 - s) / temperature per cell; the
    keys of mask_logit_gradients; no parameter gets a .grad."""
    import dataclasses

    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path)
    model = task.model.eval()
    with torch.no_grad():
        model.attention.out.bias.zero_()
    cfg = dataclasses.replace(task.loss_config, lambda_attention=0.7, gamma1=0.6, gamma0=0.4,
                              lambda_reg=0.3, detach_reweight=False)
    out = tasks.straight_through_outputs(model, batch["raster"], batch["ego_state"])
    z = out["attention_logits"]
    terms = losses.mask_loss_terms(out, batch, cfg, grid=task.model_config.grid)
    assert tuple(terms) == losses.MASK_TERMS
    grads = {k: torch.autograd.grad(v, z, retain_graph=True)[0] for k, v in terms.items()}
    l_cls, l_reg = losses.detection_losses(out, batch, cfg)
    (g_det,) = torch.autograd.grad(cfg.lambda_cls * l_cls + cfg.lambda_reg * l_reg, z,
                                   retain_graph=True)
    torch.testing.assert_close(grads["cls"] + grads["reg"] + grads["reweight"], g_det,
                               rtol=1e-4, atol=1e-9)
    assert float(grads["reweight"].abs().sum()) > 0
    s = torch.sigmoid(z.detach() / task.model_config.temperature)
    want = 0.7 / z.numel() * s * (1 - s) / task.model_config.temperature
    torch.testing.assert_close(grads["sparsity"], want, rtol=1e-5, atol=1e-12)
    # every sparsity gradient is positive: a push off everywhere
    assert losses.gradient_stats(grads["sparsity"])[1] == 1.0
    stats = tasks.mask_logit_gradients(model, batch, cfg)
    assert set(stats) == {f"mask_grad{s}_{t}" for s in ("", "_sign", "_corridor")
                          for t in losses.MASK_TERMS} | {f"mask_value_corridor_{t}"
                                                         for t in losses.MASK_TERMS}
    assert stats["mask_grad_sparsity"] == pytest.approx(float(torch.linalg.vector_norm(want)),
                                                        rel=1e-5)
    assert stats["mask_grad_sign_sparsity"] == 1.0
    assert all(p.grad is None for p in model.parameters())


def test_a_model_without_a_mask_has_no_mask_diagnostics(tiny_logs, tmp_path):
    task, _ = _tiny_task_and_batch(tiny_logs, tmp_path, agent="dense")
    assert task.mask_diagnostics(task.model, object()) == {}


TINY = ["--batch-size", "2", "--workers", "0", "--threads", "1", "--val-batches", "1",
        "--log-every", "1", "--no-progress", *sum((["--model", m] for m in TINY_MODEL), []),
        *sum((["--loss", m] for m in TINY_LOSS), [])]


def test_a_tiny_sa_nmp_run_logs_the_mask_diagnostics(tiny_logs, tmp_path):
    """The entry point: val_mask_* in train.jsonl and TensorBoard at each validation, the
    coverage equal to the coverage of last.pt's mask computed directly on the listed frames."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from pad_sim.agents.model_config import ModelConfig
    from pad_sim.agents.sanmp import SANMP
    from pad_sim.config import from_mapping
    from pad_sim.envs import frames as F
    from pad_sim.episode_log import load
    from pad_sim.train.checkpoint import load_checkpoint
    from pad_sim.train.dataset import env_config_of

    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "pad_sim.train", "--agent", "sa-nmp", "--logs", str(tiny_logs),
         "--out", str(out), "--steps", "3", "--val-every", "2", "--diag-frames", "3",
         *TINY],
        capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]
    keys = {f"val_mask_grad{s}_{t}" for s in ("", "_sign") for t in losses.MASK_TERMS}
    keys |= {"val_mask_corridor", "val_mask_actors_now", "val_mask_actors_future",
             "val_mask_sparsity"}  # no corridor cell beyond 10 m on the tiny 24 m grid
    validated = [x for x in lines if "val_loss" in x]
    assert [x["step"] for x in validated] == [2, 3]
    for line in validated:
        assert keys <= set(line), keys - set(line)
        assert all(np.isfinite(line[k]) for k in keys)
        assert all(-1 <= line[f"val_mask_grad_sign_{t}"] <= 1 for t in losses.MASK_TERMS)
        assert line["val_mask_grad_sparsity"] > 0 and line["val_mask_grad_sign_sparsity"] == 1
    acc = EventAccumulator(str(out / "tb"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("val/mask_corridor")] == [2, 3]
    # directly: last.pt's eval mask on the listed frames, the same pooled coverage
    ckpt = load_checkpoint(out / "last.pt")
    model = SANMP(config=from_mapping(ModelConfig, ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    model.eval()
    masks, regions = [], []
    for fr in json.loads((out / "diagnostic_frames.json").read_text()):
        log = load(fr["log"])
        obs, info = F.observe(log, fr["step"], env_config_of(log), F.FrameCache())
        ego = torch.tensor([[info["ego_speed_mps"], info.get("ego_curvature_1pm", 0.0)]],
                           dtype=torch.float32)
        with torch.no_grad():
            m = model(torch.from_numpy(np.asarray(obs, np.float32))[None], ego_state=ego)["mask"]
        masks.append(m[0, 0].numpy())
        regions.append(mc.coverage_regions(info["labels"], model.config.grid,
                                              model.config.half_shape))
    direct = mc.mask_coverage(masks, regions)
    for key, value in direct.items():
        assert lines[-1][f"val_{key}"] == pytest.approx(value, abs=1e-12), key
    assert all(0 <= v <= 1 for v in direct.values())


def test_switching_one_tile_on_is_measured_on_the_models_own_forward(tiny_logs, tmp_path):
    """tile_switch_effects: the eval mask through outputs_with_tile_mask is model()'s forward
    exactly; a difference per tile the mask leaves off (NaN on the kept ones), the same in
    chunks of 24 as one tile per pass."""
    task, batch = _tiny_task_and_batch(tiny_logs, tmp_path,
                                       model=("attention_keep=0.1", "attention_tile=4"))
    model = task.model.eval()
    c = task.model_config
    with torch.no_grad():
        want = model(batch["raster"], ego_state=batch["ego_state"])
    tiles = tile_values(want["mask"].float(), c.attention_tile)
    got = tasks.outputs_with_tile_mask(model, batch["raster"], batch["ego_state"], tiles)
    torch.testing.assert_close(got["cost_volume"].float(), want["cost_volume"].float(),
                               rtol=0, atol=0)
    frames = tasks.tile_switch_effects(model, batch, task.loss_config)
    one = tasks.tile_switch_effects(model, batch, task.loss_config, chunk=1)
    assert len(frames) == batch["raster"].shape[0]
    for f, g, t in zip(frames, one, tiles[:, 0].numpy(), strict=True):
        assert np.array_equal(np.isnan(f["delta"]), t == 1)  # kept tiles: no difference
        assert np.isfinite(f["delta"][t == 0]).all() and f["corridor"].shape == t.shape
        np.testing.assert_allclose(f["delta"], g["delta"], rtol=1e-5, atol=1e-6)
        assert f["base"] == pytest.approx(g["base"])


def test_switch_effects_summary_known_answers():
    nan = np.nan
    cor = np.array([[True, True], [False, False]])
    frames = [{"delta": np.array([[-2.0, -2.0], [0.0, nan]]), "corridor": cor, "base": 1.0},
              {"delta": np.array([[nan, 1.0], [-1.0, 1.0]]), "corridor": cor, "base": 1.0}]
    s = tasks.summarise_switch_effects(frames)
    # frame 1: corridor -(-2) = 2, rest -0 = 0, sd of [-2, -2, 0] = 0.943; frame 2: corridor -1,
    # rest mean -(0) = 0, sd of [1, -1, 1] = 0.943
    sd = np.std([-2.0, -2.0, 0.0])
    assert s["corridor_push"] == pytest.approx(((2.0 - 0.0) / sd + (-1.0 - 0.0) / sd) / 2)
    assert s["best_in_corridor"] == 0.5
    assert s["corridor_share"] == pytest.approx((2 / 3 + 1 / 3) / 2)
    assert s["mean_corridor"] == pytest.approx((-2.0 + 1.0) / 2)
    assert s["mean_rest"] == pytest.approx((0.0 + 0.0) / 2)
    assert s["helps_share"] == pytest.approx((2 / 3 + 1 / 3) / 2) and s["frames"] == 2


def test_a_tile_is_on_the_corridor_when_any_of_its_cells_is():
    cells = np.zeros((2, 4, 6), bool)
    cells[0, 3, 5] = True           # the last cell of the bottom-right tile
    cells[1, 0, 0] = cells[1, 1, 1] = True
    got = tasks.tiles_holding(cells, 2)
    assert got.shape == (2, 2, 3)
    assert got[0].tolist() == [[False, False, False], [False, False, True]]
    assert got[1].tolist() == [[True, False, False], [False, False, False]]
    assert np.array_equal(tasks.tiles_holding(cells, 1), cells)
