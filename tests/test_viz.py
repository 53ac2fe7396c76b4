"""Human view: shape/dtype, and overlays drawn where the grid convention puts them."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.grid import GridSpec
from pad_sim.lidar import LidarConfig, channel_names
from pad_sim.raster import MAP_CHANNELS
from pad_sim.viz import (
    ACTOR_COLOUR,
    BACKGROUND,
    EGO_COLOUR,
    LIDAR_COLOUR,
    MAP_COLOURS,
    PLAN_COLOUR,
    render_rgb,
)

GRID = GridSpec()
CFG = LidarConfig()
NAMES = channel_names(CFG) + MAP_CHANNELS
S = 4


def empty_obs() -> np.ndarray:
    return np.zeros((len(NAMES), *GRID.shape), np.float32)


def px(x: float, y: float) -> tuple[int, int]:
    """Image pixel (row, col) holding ego-frame point (x, y) at scale S."""
    r, c = np.floor(GRID.to_pixel(np.array([x, y])) * S).astype(int)
    return int(r), int(c)


def test_shape_dtype_and_background():
    img = render_rgb(empty_obs(), NAMES, GRID, scale=S)
    assert img.shape == (160 * S, 96 * S, 3) and img.dtype == np.uint8
    assert tuple(img[0, 0]) == BACKGROUND
    r, c = px(0.0, 0.0)
    assert tuple(img[r, c]) == EGO_COLOUR  # the ego is always drawn at the origin
    assert render_rgb(empty_obs(), NAMES, GRID, scale=1).shape == (160, 96, 3)


def test_plan_is_drawn_where_expected():
    plan = np.array([[5.0, 0.0, 0.0], [10.0, 2.0, 0.2], [20.0, 2.0, 0.0],
                     [30.0, 2.0, 0.0], [40.0, 2.0, 0.0], [50.0, 2.0, 0.0]])
    img = render_rgb(empty_obs(), NAMES, GRID, plan=plan, scale=S)
    # Waypoint (10, 2): grid row (64 - 10) / 0.5 = 108, col (24 - 2) / 0.5 = 44 -> image (432, 176).
    assert px(10.0, 2.0) == (432, 176)
    assert tuple(img[432, 176]) == PLAN_COLOUR
    assert tuple(img[px(15.0, 2.0)]) == PLAN_COLOUR  # on the polyline between waypoints
    assert tuple(img[px(15.0, -5.0)]) == BACKGROUND  # nowhere near it
    plain = render_rgb(empty_obs(), NAMES, GRID, scale=S)
    assert tuple(plain[432, 176]) != PLAN_COLOUR


def test_map_lidar_and_boxes():
    obs = empty_obs()
    obs[NAMES.index("drivable"), :, 40:56] = 1
    obs[NAMES.index("lidar_t0_z1"), 20, 30] = 1  # current sweep
    obs[NAMES.index("lidar_t5_z0"), 20, 60] = 1  # an older sweep
    boxes = np.array([[30.0, -10.0, 0.0, 4.0, 2.0], [np.nan, 0, 0, 1, 1]])
    img = render_rgb(obs, NAMES, GRID, actor_boxes=boxes, scale=S)
    assert tuple(img[100 * S + 1, 45 * S + 1]) == MAP_COLOURS["drivable"]
    assert tuple(img[20 * S + 1, 30 * S + 1]) == LIDAR_COLOUR
    old = img[20 * S + 1, 60 * S + 1].astype(int)
    assert 0 < np.abs(old - np.array(BACKGROUND)).sum() < np.abs(
        np.array(LIDAR_COLOUR) - np.array(BACKGROUND)).sum()  # older sweeps are fainter
    # Box front edge at x = 32, spanning y in [-11, -9]: its outline passes image pixel
    # of (32, -10).
    r, c = px(32.0, -10.0)
    assert tuple(img[r, c]) == ACTOR_COLOUR or tuple(img[r - 1, c]) == ACTOR_COLOUR


def test_attention_and_cost_volume_overlays():
    att = np.zeros((40, 24))
    att[:20, :12] = 1.0  # front-left quarter, at a quarter of the grid resolution
    img = render_rgb(empty_obs(), NAMES, GRID, attention=att, scale=S)
    fl, br = img[10, 10].astype(int), img[-10, -10].astype(int)
    assert fl[0] > fl[1] + 40 and tuple(br) == BACKGROUND  # translucent red fill
    cv = np.zeros((6, 160, 96))
    cv[:, :, :48] = 1.0
    img = render_rgb(empty_obs(), NAMES, GRID, cost_volume=cv, scale=S)
    assert np.abs(img[5, 5].astype(int) - img[5, -5].astype(int)).sum() > 50


def test_bad_inputs():
    with pytest.raises(ValueError, match="obs"):
        render_rgb(np.zeros((3, 10, 10)), ("a", "b", "c"), GRID)
    with pytest.raises(ValueError, match="channel names"):
        render_rgb(empty_obs(), NAMES[:-1], GRID)
    with pytest.raises(ValueError, match="scale"):
        render_rgb(empty_obs(), NAMES, GRID, scale=0)
    with pytest.raises(ValueError, match="plan"):
        render_rgb(empty_obs(), NAMES, GRID, plan=np.zeros(6))


def test_cost_volume_is_one_time_slice_not_a_sum():
    from pad_sim.viz import cost_slice

    cv = np.zeros((6, 160, 96))
    cv[5, :, :48] = 1.0  # only the last slice (t = 3 s) differs between left and right
    cv[0, :, 48:] = 5.0
    assert cost_slice(cv, -1)[0, 0] == 1.0 and cost_slice(cv, 0)[0, -1] == 5.0
    last = render_rgb(empty_obs(), NAMES, GRID, cost_volume=cv, scale=S)
    first = render_rgb(empty_obs(), NAMES, GRID, cost_volume=cv, cost_index=0, scale=S)
    assert (last[5, 5] > last[5, -5]).any() and (first[5, -5] > first[5, 5]).any()
    with pytest.raises(ValueError, match="cost_index"):
        cost_slice(cv, 6)


def test_attention_is_outlined_and_translucent():
    from pad_sim.viz import ATTENTION_COLOUR, ATTENTION_FILL_ALPHA

    att = np.zeros((160, 96))
    att[40:80, 20:60] = 1.0
    img = render_rgb(empty_obs(), NAMES, GRID, attention=att, scale=1)
    assert tuple(img[40, 30]) == ATTENTION_COLOUR and tuple(img[79, 30]) == ATTENTION_COLOUR
    inside = np.round(np.array(BACKGROUND) * (1 - ATTENTION_FILL_ALPHA)
                      + np.array(ATTENTION_COLOUR) * ATTENTION_FILL_ALPHA)
    assert np.abs(img[60, 40].astype(int) - inside).max() <= 1  # the scene shows through
    assert tuple(img[20, 30]) == BACKGROUND


def test_cost_panel_has_a_colour_bar_and_a_stated_time():
    from pad_sim.viz import cost_panel

    cv = np.zeros((6, 160, 96))
    cv[5] = np.linspace(0.0, 1.0, 96)[None, :]
    panel = cost_panel(cv, 5, GRID, scale=2, plan_times_s=[0.5, 1, 1.5, 2, 2.5, 3.0])
    assert panel.dtype == np.uint8 and panel.shape[0] == 160 * 2 + 54
    bar = panel[34:34 + 320, 6 + 192 + 6 + 5]  # the colour bar column: high cost on top
    assert np.abs(bar[0].astype(int) - bar[-1].astype(int)).sum() > 200


def test_annotated_frame_is_even_with_text_and_legend():
    from pad_sim.viz import LEGEND, annotate

    scene = np.zeros((101, 57, 3), np.uint8)
    frame = annotate(scene, ["agent | mode | highway seed 0 | t = 1.0 s", "events: none"])
    assert frame.shape[0] % 2 == 0 and frame.shape[1] % 2 == 0
    top = frame[:40]
    assert (top < 100).any()  # text drawn above the scene
    legend = frame[46 + 101:]  # below the text lines and the scene
    for _, colour in LEGEND[:2]:
        assert (np.abs(legend.astype(int) - colour).sum(-1) == 0).any()
