"""The raster contract (the card's channel names and grid are checked against the env) and the
validation planning metric (the inference planner, never the expert among the candidates)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from train_fixtures import TINY_GRID, TINY_LOSS, TINY_MODEL, synthetic_log

from pad_sim.agents import make_agent
from pad_sim.agents.learned import RasterContractError, plan_from_cost_volume
from pad_sim.grid import GridSpec
from pad_sim.sampler import TrajectorySampler
from pad_sim.train.dataset import raster_spec, split_logs
from pad_sim.train.loop import TrainArgs

FINE_GRID = {"x_min_m": -8.0, "x_max_m": 32.0, "y_half_m": 12.0, "resolution_m": 0.25}
"""40 m x 24 m at 0.25 m/px: 160 x 96 pixels, the shape of the shipped agents' 80 m x 48 m grid."""


def test_a_grid_of_the_same_shape_but_other_metres_is_refused():
    """The issue's case: an env with a 0.25 m/px, 40 x 24 m grid (still 160 x 96) must not drive
    `dense` silently."""
    from pad_sim.envs.pad_env import PadEnv

    env = PadEnv("highway", grid=FINE_GRID, duration_s=2.0)
    try:
        obs, info = env.reset(seed=0)
        agent = make_agent("dense")
        assert obs.shape == (agent.config.in_channels, *agent.config.grid.shape)  # same shape
        agent.reset(info)
        with pytest.raises(RasterContractError) as err:
            agent.act(obs, info)
        msg = str(err.value)
        assert "0.25 m/px" in msg and "0.5 m/px" in msg and "'dense'" in msg, msg
        # the env's own attributes say the same
        with pytest.raises(RasterContractError, match="0.25 m/px"):
            agent.check_observation(obs.shape, grid=env.cfg.grid,
                                    channel_names=env.channel_names)
    finally:
        env.close()


def test_channel_names_and_shape_mismatches_name_both():
    agent = make_agent("road-mask")
    names = agent.config.channel_names
    assert len(names) == agent.config.in_channels and names[-5:][0] == "drivable"
    shape = (agent.config.in_channels, *agent.config.grid.shape)
    agent.check_observation(shape, grid=agent.config.grid, channel_names=names)  # passes
    swapped = (*names[:-5], "centerline", "drivable", *names[-3:])
    with pytest.raises(RasterContractError, match=r"index 31.*centerline.*drivable"):
        agent.check_observation(shape, channel_names=swapped)
    with pytest.raises(RasterContractError, match=r"\(35, 160, 96\).*\(36, 160, 96\)"):
        agent.check_observation((35, 160, 96))


def test_a_dataset_has_one_raster_contract(tmp_path):
    synthetic_log(0).save(tmp_path / "a_000.npz")
    synthetic_log(1, grid=dict(TINY_GRID, resolution_m=0.25)).save(tmp_path / "b_001.npz")
    train_logs, _ = split_logs(tmp_path, 5)
    with pytest.raises(ValueError, match=r"b_001\.npz: its raster .* differs"):
        raster_spec(train_logs)


def test_the_trained_model_records_the_contract(tiny_logs):
    from pad_sim.envs.frames import channel_names
    from pad_sim.episode_log import load
    from pad_sim.train import tasks
    from pad_sim.train.dataset import env_config_of

    paths, _ = split_logs(tiny_logs, 5)
    args = TrainArgs(agent="dense", out="unused", model=TINY_MODEL, loss=TINY_LOSS)
    cfg = tasks.build_task(args, raster_spec(paths)).model_config
    env_cfg = env_config_of(load(paths[0]))
    assert cfg.channel_names == channel_names(env_cfg) and cfg.grid == env_cfg.grid
    assert cfg.plan_speed_scale_mps == 20.0  # the header's scales are config (and card) fields


def _zigzag_expert() -> np.ndarray:
    """A 3 s expert path at 5 m/s that weaves +-0.6 m: no sampled candidate is exactly it."""
    k = np.arange(1, 7)
    return np.stack([2.5 * k, 0.6 * (-1.0) ** k, np.zeros(6)], 1)


def _volume_cheapest_on(traj: np.ndarray, grid: GridSpec) -> np.ndarray:
    """(T, H, W) cost 1 everywhere but 0 within 1.5 px of ``traj``'s waypoint t at step t."""
    h, w = grid.shape
    rows, cols = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    vol = np.ones((len(traj), h, w), np.float32)
    for t, (x, y, _) in enumerate(traj):
        r, c = grid.to_pixel(np.array([x, y]))
        vol[t][np.hypot(rows - r, cols - c) <= 1.5] = 0.0
    return vol


def test_the_validation_metric_plans_like_inference_and_never_sees_the_expert(monkeypatch):
    """With a cost volume whose cheapest trajectory is the expert's own, a metric that puts the
    expert among the candidates scores 0 m (the bug of issue 14). The validation metric must
    score what the agent would drive: the sampler's argmin, as LearnedAgent plans."""
    from pad_sim.agents.model_config import ModelConfig
    from pad_sim.train import losses, tasks

    grid = GridSpec(**TINY_GRID)
    expert = _zigzag_expert()
    vol = _volume_cheapest_on(expert, grid)
    speed, curvature = 5.0, 0.0

    class Fixed(torch.nn.Module):
        def forward(self, x, ego_state=None):
            return {"cost_volume": torch.from_numpy(vol)[None].expand(len(x), -1, -1, -1),
                    "mask": None}

    monkeypatch.setattr(losses, "total_loss", lambda out, batch, cfg, grid: (
        torch.zeros(()), {"plan": torch.zeros(())}))
    cfg = ModelConfig(in_channels=7, grid=grid, mask="none")
    task = tasks.PlannerTask(agent="dense", model=Fixed(), model_config=cfg,
                             loss_config=losses.LossConfig())
    negatives = torch.from_numpy(np.stack([expert + [0.0, 3.0, 0.0]] * 4)).float()[None]
    batch = {"raster": torch.zeros(1, 7, *grid.shape),
             "ego_state": torch.tensor([[speed, curvature]]),
             "ego_motion": torch.tensor([[speed, curvature]], dtype=torch.float64),
             "expert": torch.from_numpy(expert).float()[None], "negatives": negatives,
             "violations": torch.zeros(1, 4, 6)}
    metrics = task.evaluate(task.model, batch)

    planned, candidates, _ = plan_from_cost_volume(vol, (speed, curvature),
                                                   TrajectorySampler(None, 0), grid)
    want = float(np.linalg.norm(planned[-1, :2] - expert[-1, :2]))
    assert not (np.abs(candidates - expert).max(axis=(1, 2)) < 1e-6).any()  # expert not sampled
    assert metrics["expert_rank_frac"] == 0.0  # the expert is the cheapest trajectory ...
    assert metrics["plan_l2_3s_m"] > 0.05  # ... yet the planner cannot pick it: not 0 m
    assert metrics["plan_l2_3s_m"] == pytest.approx(want, abs=1e-6)
    assert metrics["cv_l2_3s_m"] == pytest.approx(
        float(np.linalg.norm(candidates[0, -1, :2] - expert[-1, :2])), abs=1e-6)


def test_validation_calls_the_inference_planner(tiny_logs, tmp_path, monkeypatch):
    """Every validation frame is planned by pad_sim.agents.learned.plan_from_cost_volume with the
    frame's own (speed, curvature) and the inference sampler, and no candidate is the expert."""
    from pad_sim.agents import learned
    from pad_sim.train.loop import train

    seen = []
    real = learned.plan_from_cost_volume

    def spy(cost_volume, ego, sampler, grid):
        best, trajs, costs = real(cost_volume, ego, sampler, grid)
        seen.append((ego, trajs, sampler.cfg.num_samples))
        return best, trajs, costs

    monkeypatch.setattr(learned, "plan_from_cost_volume", spy)
    summary = train(TrainArgs(agent="dense", logs=str(tiny_logs), out=str(tmp_path / "run"),
                              steps=1, batch_size=2, workers=0, val_batches=1, progress=False,
                              tensorboard=False, model=TINY_MODEL, loss=TINY_LOSS))
    assert len(seen) == 2 and summary["metrics"]["val_plan_l2_3s_m"] > 0
    for ego, trajs, n in seen:
        assert ego == pytest.approx((20.0, 0.0), abs=1e-3) and n == 2000 == len(trajs)
