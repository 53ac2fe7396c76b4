"""The actor-cost term (pad_sim.train.losses.actor_cost_loss, lambda_actor_cost): known answers
on a hand-built cost volume, its gradient, and the targets the training task adds for it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from train_fixtures import TINY_LOSS, TINY_MODEL

from pad_sim.train.losses import LossConfig, actor_cost_loss, sweep_cells


def _volume():
    # one slice of 2 x 6 cells costing 0 .. 11; the actor is the cell costing 0
    cost = torch.arange(12, dtype=torch.float32).reshape(1, 1, 2, 6).requires_grad_(True)
    actors = torch.zeros(1, 1, 2, 6, dtype=torch.bool)
    actors[0, 0, 0, 0] = True
    return cost, actors, torch.ones(1, 2, 6, dtype=torch.bool)


def test_known_answer_and_the_gradient_pushes_only_the_actor_up():
    cost, actors, road = _volume()
    # road = the 11 other cells, 1 .. 11: mean 6, SD sqrt(10); the actor is (0 - 6) / sqrt(10)
    loss = actor_cost_loss(cost, actors, road, 1.5)
    assert float(loss.detach()) == pytest.approx(1.5 + 6 / np.sqrt(10), rel=1e-6)
    loss.backward()
    grad = cost.grad[0, 0]
    assert float(grad[0, 0]) == pytest.approx(-1 / np.sqrt(10), rel=1e-5)  # descent raises it
    assert (grad.flatten()[1:] == 0).all()  # the road's statistics are held fixed


def test_an_actor_above_the_margin_costs_nothing_and_no_actor_is_zero():
    cost, actors, road = _volume()
    with torch.no_grad():
        cost[0, 0, 0, 0] = 6 + 2.0 * np.sqrt(10)  # 2 SDs above the road: past the 1.5 margin
    # the road's SD does not change (the actor cell is not road)
    assert float(actor_cost_loss(cost, actors, road, 1.5)) == 0.0
    assert float(actor_cost_loss(cost, actors, road, 2.5)) == pytest.approx(0.5, rel=1e-5)
    none = actor_cost_loss(cost, torch.zeros_like(actors), road, 1.5)
    assert float(none) == 0.0 and none.requires_grad
    with pytest.raises(ValueError, match="do not fit the cost volume"):
        actor_cost_loss(cost, actors[..., :3], road, 1.5)


def test_the_weight_is_checked_and_the_task_adds_the_targets(tiny_logs, tmp_path):
    from pad_sim.train.loop import TrainArgs, train

    with pytest.raises(ValueError, match="lambda_actor_cost"):
        LossConfig(lambda_actor_cost=-1.0)
    args = TrainArgs(agent="dense", logs=str(tiny_logs), out=str(tmp_path / "run"), steps=2,
                     batch_size=2, workers=0, val_batches=1, log_every=1, progress=False,
                     model=TINY_MODEL, loss=(*TINY_LOSS, "lambda_actor_cost=1.0",
                                             "lambda_offroad_cost=0.5"),
                     checkpoint_every=1)
    train(args)
    import json

    rows = [json.loads(x) for x in (tmp_path / "run" / "train.jsonl").read_text().splitlines()]
    for part in ("train_actor_cost", "train_offroad_cost"):
        assert any(part in r for r in rows), part
        assert all(r[part] >= 0 for r in rows if part in r)
    with pytest.raises(ValueError, match="lambda_offroad_cost"):
        LossConfig(lambda_offroad_cost=float("nan"))


def test_a_swept_box_holds_its_neighbouring_steps_and_no_more():
    cells = torch.zeros(2, 6, 3, 3, dtype=torch.bool)
    cells[0, 2, 1, 1] = True  # one actor cell at step 2 of the first sample
    cells[1, 5, 0, 0] = True  # and at the last step of the second
    assert torch.equal(sweep_cells(cells, 0), cells)
    one = sweep_cells(cells, 1)
    assert one[0, :, 1, 1].tolist() == [False, True, True, True, False, False]
    assert one[1, :, 0, 0].tolist() == [False, False, False, False, True, True]
    assert int(one.sum()) == 5  # nothing else is marked
    assert sweep_cells(cells, 9)[0, :, 1, 1].all()  # beyond the horizon: every step
    assert not cells[0, 1, 1, 1]  # the input is not changed
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="actor_cost_sweep must be an integer >= 0"):
            LossConfig(actor_cost_sweep=bad)
