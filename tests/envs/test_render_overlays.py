"""env.render() draws a learned agent's attention mask and cost volume over the scene."""

import gymnasium as gym
import numpy as np
import pytest

import pad_sim  # noqa: F401


def test_overlays_change_the_frame_where_they_are_drawn():
    env = gym.make("PAD-v0", scenario="highway", render_mode="rgb_array", vehicles_count=5,
                   duration_s=5.0)
    obs, _ = env.reset(seed=0)
    plain = env.render().astype(int)
    h, w = obs.shape[1:]
    attention = np.zeros((h // 2, w // 2))
    attention[:10, :10] = 1.0  # the front-left corner only
    env.unwrapped.set_overlays(attention=attention)
    shown = env.render().astype(int)
    scale = shown.shape[0] // h
    corner = (slice(0, 20 * scale), slice(0, 20 * scale))
    rest = (slice(40 * scale, None), slice(40 * scale, None))
    assert (shown[corner][..., 0] > plain[corner][..., 0]).mean() > 0.9  # redder where attended
    np.testing.assert_array_equal(shown[rest], plain[rest])  # untouched elsewhere
    cost = np.zeros((6, h, w))
    cost[:, h // 2 :, :] = 1.0
    env.unwrapped.set_overlays(cost_volume=cost)
    assert not np.array_equal(env.render(), plain)
    with pytest.raises(ValueError, match="grid"):
        env.unwrapped.set_overlays(cost_volume=np.zeros((6, 10, 10)))
    env.reset(seed=1)  # a new episode starts without overlays
    env.close()
