"""Cost-volume scoring: bilinear sum vs scipy's map_coordinates and hand-built volumes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from pad_sim.cost_volume import OUT_OF_GRID_COST, select, trajectory_costs, waypoint_costs
from pad_sim.grid import GridSpec

GRID = GridSpec()
T = 6


def _reference(vol: np.ndarray, trajs: np.ndarray, grid: GridSpec, out_cost: float) -> np.ndarray:
    """Independent: scipy bilinear at (row - 0.5, col - 0.5), edge-replicated, loop over t."""
    rc = grid.to_pixel(trajs[..., :2])  # (N, T, 2) continuous, centres at +0.5
    total = np.zeros(len(trajs))
    h, w = vol.shape[1:]
    for t in range(vol.shape[0]):
        r, c = rc[:, t, 0], rc[:, t, 1]
        val = map_coordinates(vol[t], [r - 0.5, c - 0.5], order=1, mode="nearest")
        inside = (r >= 0) & (r <= h) & (c >= 0) & (c <= w)
        total += np.where(inside, val, out_cost)
    return total


def _random_trajs(rng, n, grid, margin=10.0):
    x = rng.uniform(grid.x_min_m - margin, grid.x_max_m + margin, (n, T))
    y = rng.uniform(-grid.y_half_m - margin, grid.y_half_m + margin, (n, T))
    return np.stack([x, y, rng.uniform(-np.pi, np.pi, (n, T))], -1)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_matches_map_coordinates_on_random_volumes(dtype):
    rng = np.random.default_rng(0)
    for grid in (GRID, GridSpec(x_min_m=-5.0, x_max_m=20.0, y_half_m=6.0, resolution_m=0.25)):
        vol = rng.normal(size=(T, *grid.shape))
        trajs = _random_trajs(rng, 3000, grid)
        got = trajectory_costs(vol.astype(dtype), trajs, grid, out_of_grid_cost=77.0)
        want = _reference(vol, trajs, grid, 77.0)
        tol = 1e-10 if dtype == np.float64 else 1e-4
        np.testing.assert_allclose(got, want, atol=tol * 10, rtol=tol)


def test_clamp_mode_reads_the_border():
    rng = np.random.default_rng(1)
    vol = rng.normal(size=(T, *GRID.shape))
    trajs = _random_trajs(rng, 500, GRID, margin=30.0)
    got = trajectory_costs(vol, trajs, GRID, out_of_grid_cost=None)
    rc = GRID.to_pixel(trajs[..., :2])
    want = sum(map_coordinates(vol[t], [rc[:, t, 0] - 0.5, rc[:, t, 1] - 0.5], order=1,
                               mode="nearest") for t in range(T))
    np.testing.assert_allclose(got, want, atol=1e-10)


def test_pixel_centres_return_the_pixel_value_and_midpoints_average():
    vol = np.zeros((T, *GRID.shape))
    r, c = 40, 30
    vol[2, r, c] = 8.0
    x, y = GRID.pixel_centres()[r, c]
    traj = np.zeros((3, T, 3))
    traj[:, :, 0] = -10.0  # elsewhere: cost 0
    traj[0, 2, :2] = (x, y)  # on the centre
    traj[1, 2, :2] = (x + GRID.resolution_m / 2, y)  # half way to the pixel in front (row r-1)
    traj[2, 2, :2] = (x + GRID.resolution_m / 4, y - GRID.resolution_m / 4)  # quarter diagonal
    np.testing.assert_allclose(trajectory_costs(vol, traj, GRID), [8.0, 4.0, 8.0 * 0.75 * 0.75])


def test_time_steps_read_their_own_slice():
    vol = np.broadcast_to(np.arange(T, dtype=float)[:, None, None] * 10, (T, *GRID.shape)).copy()
    traj = np.zeros((1, T, 3))
    traj[0, :, 0] = np.linspace(1, 30, T)
    np.testing.assert_allclose(waypoint_costs(vol, traj, GRID)[0], 10 * np.arange(T))
    np.testing.assert_allclose(trajectory_costs(vol, traj, GRID), [150.0])


def test_out_of_grid_cost_default_and_configurable():
    vol = np.zeros((T, *GRID.shape))
    traj = np.zeros((2, T, 3))
    traj[0, :, 0] = np.linspace(10, 120, T)  # leaves the front edge (x_max 64 m)
    traj[1, :, 1] = -np.linspace(5, 30, T)  # leaves the right edge (y -24 m)
    n_out = (traj[0, :, 0] > GRID.x_max_m).sum(), (traj[1, :, 1] < -GRID.y_half_m).sum()
    expect = OUT_OF_GRID_COST * np.array(n_out)
    np.testing.assert_allclose(trajectory_costs(vol, traj, GRID), expect)
    np.testing.assert_allclose(trajectory_costs(vol, traj, GRID, out_of_grid_cost=2.0),
                               2.0 * np.array(n_out))


def test_select_known_answer_and_ties_to_lowest_index():
    # a wall of cost across the lane ahead at x in [20, 30] m, y > -2: only a swerve right avoids it
    vol = np.zeros((T, *GRID.shape))
    xy = GRID.pixel_centres()
    wall = (xy[..., 0] > 20) & (xy[..., 0] < 30) & (xy[..., 1] > -2)
    vol[:, wall] = 100.0
    trajs = np.zeros((4, T, 3))
    trajs[:, :, 0] = np.linspace(5, 40, T)
    trajs[1, :, 1] = 1.0  # into the wall
    trajs[2, :, 1] = -6.0  # clear
    trajs[3, :, 1] = -6.0  # clear too, same cost: the tie goes to index 2
    best, costs = select(vol, trajs, GRID)
    assert costs[0] > 0 and costs[1] > 0 and costs[2] == costs[3] == 0.0
    np.testing.assert_array_equal(best, trajs[2])
    best[:] = 0  # a copy
    assert trajs[2, 0, 1] == -6.0


def test_validation():
    vol = np.zeros((T, *GRID.shape))
    with pytest.raises(ValueError, match="cost_volume"):
        trajectory_costs(np.zeros((T, 10, 10)), np.zeros((1, T, 3)), GRID)
    with pytest.raises(ValueError, match="trajs"):
        trajectory_costs(vol, np.zeros((1, T - 1, 3)), GRID)
    bad = np.zeros((1, T, 3))
    bad[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        trajectory_costs(vol, bad, GRID)
    vol[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        select(vol, GRID.to_ego(np.zeros((1, T, 2)) + 0.5)[..., [0, 1, 0]], GRID)
