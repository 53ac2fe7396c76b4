"""Raster grid convention, strict configs and the episode-log file format."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from pad_sim.config import from_mapping, replace_strict
from pad_sim.conventions import PLAN_STEPS, STATE_DIM
from pad_sim.episode_log import EVENT_NAMES, SCHEMA_VERSION, EpisodeLog, LogError, load
from pad_sim.grid import GridSpec
from pad_sim.scene import MapGeometry


def test_grid_axis_convention():
    g = GridSpec()
    assert g.shape == (160, 96)
    # Row 0 is the far front edge, column 0 the far left edge.
    r, c = np.floor(g.to_pixel(np.array([63.9, 23.9]))).astype(int)
    assert (r, c) == (0, 0)
    r, c = np.floor(g.to_pixel(np.array([-15.9, -23.9]))).astype(int)
    assert (r, c) == (159, 95)
    # The ego origin sits 64 m from the front: row 128; centred laterally: column 48.
    assert g.ego_pixel() == (128, 48)
    centres = g.pixel_centres()
    np.testing.assert_allclose(centres[0, 0], [63.75, 23.75])
    np.testing.assert_allclose(g.to_pixel(centres), np.stack(np.meshgrid(
        np.arange(160) + 0.5, np.arange(96) + 0.5, indexing="ij"), -1))


def test_grid_rejects_bad_values():
    with pytest.raises(ValueError, match="resolution_m"):
        GridSpec(resolution_m=0)
    with pytest.raises(ValueError, match="whole number of px"):
        GridSpec(resolution_m=0.3)


@dataclass(frozen=True)
class _Inner:
    a: int = 1


@dataclass(frozen=True)
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    b: tuple[int, ...] = (1,)


def test_from_mapping_strict_and_nested():
    cfg = from_mapping(_Outer, {"inner": {"a": 3}, "b": [1, 2]})
    assert cfg == _Outer(inner=_Inner(a=3), b=(1, 2))
    with pytest.raises(ValueError, match=r"_Outer.inner: unknown config key\(s\) \['c'\]"):
        from_mapping(_Outer, {"inner": {"c": 3}})
    with pytest.raises(ValueError, match="typo"):
        replace_strict(cfg, {"typo": 1})
    assert replace_strict(cfg, {"inner": {"a": 5}}).inner.a == 5


def _log(steps=12, vehicles=3, plans=2):
    rng = np.random.default_rng(0)
    return EpisodeLog(
        states=rng.normal(size=(steps, vehicles, STATE_DIM)),
        valid=np.ones((steps, vehicles), bool),
        plans=rng.normal(size=(plans, PLAN_STEPS, 3)),
        plan_steps=np.arange(plans) * 5,
        events=np.zeros((steps, len(EVENT_NAMES))),
        collided_with=-np.ones(steps, np.int64),
        map=MapGeometry(centerlines=(np.zeros((4, 2)),), solid_lines=(), dashed_lines=(),
                        lane_polygons=(np.array([[0, 0], [1, 0], [1, 1.0]]),),
                        route=np.zeros((2, 2))),
        meta={"scenario": "highway", "seed": 3, "sim_dt_s": 0.1, "plan_every": 5},
    )


def test_log_round_trip(tmp_path):
    log = _log()
    back = load(log.save(tmp_path / "a.npz"))
    np.testing.assert_array_equal(back.states, log.states)
    np.testing.assert_array_equal(back.plans, log.plans)
    assert back.meta["seed"] == 3 and back.meta["schema_version"] == SCHEMA_VERSION
    assert len(back.map.centerlines) == 1 and back.map.solid_lines == ()
    scene = back.scene(4)
    np.testing.assert_array_equal(scene.ego, log.states[4, 0])
    assert list(scene.actor_ids) == [1, 2]


def test_log_refuses_corrupt_truncated_and_newer(tmp_path, monkeypatch):
    path = _log().save(tmp_path / "a.npz")
    raw = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(LogError, match="corrupt or truncated"):
        load(tmp_path / "t.npz")
    with pytest.raises(LogError, match="no such log"):
        load(tmp_path / "missing.npz")
    import pad_sim.episode_log as el

    monkeypatch.setattr(el, "SCHEMA_VERSION", SCHEMA_VERSION + 1)
    _log().save(tmp_path / "new.npz")
    monkeypatch.setattr(el, "SCHEMA_VERSION", SCHEMA_VERSION)
    with pytest.raises(LogError, match="newer"):
        load(tmp_path / "new.npz")


def test_log_rejects_inconsistent_shapes():
    log = _log()
    with pytest.raises(LogError, match="plans"):
        EpisodeLog(**{**log.__dict__, "plans": np.zeros((2, 5, 3))})


def test_read_npz_returns_what_np_load_returns(tmp_path):
    """The fast reader against numpy's own: every dtype, shape (0-d, empty, 3-d), memory order
    and value of a written archive, writable; headers it does not match fall back to numpy."""
    import io

    from pad_sim.episode_log import read_npz

    rng = np.random.default_rng(1)
    arrays = {
        "f8": rng.normal(size=(5, 4, 3)), "b": rng.random((7, 2)) > 0.5,
        "i8": np.arange(6, dtype=np.int64), "u1": np.frombuffer(b'{"a": 1}', np.uint8),
        "f4_fortran": np.asfortranarray(rng.normal(size=(3, 5)).astype(np.float32)),
        "scalar": np.array(2.5), "empty": np.zeros((0, 2)), "big_endian": np.arange(4, dtype=">i4"),
        "structured": np.zeros(3, dtype=[("x", "<f8"), ("n", "<i4")]),
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    with np.load(io.BytesIO(buf.getvalue()), allow_pickle=False) as z:
        ref = {k: z[k] for k in z.files}
    got = read_npz(buf.getvalue())
    assert got.keys() == ref.keys()
    for k, a in ref.items():
        b = got[k]
        assert (b.dtype, b.shape, b.flags.f_contiguous, b.flags.c_contiguous) == (
            a.dtype, a.shape, a.flags.f_contiguous, a.flags.c_contiguous), k
        assert b.tobytes() == a.tobytes() and b.flags.writeable, k
    # a real log, bit for bit
    path = _log().save(tmp_path / "a.npz")
    with np.load(path, allow_pickle=False) as z:
        assert all(np.array_equal(read_npz(path.read_bytes())[k], z[k]) for k in z.files)
    obj = io.BytesIO()
    np.savez(obj, o=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="allow_pickle"):
        read_npz(obj.getvalue())


def test_dataset_reads_each_log_once_and_rereads_a_rewritten_one(tmp_path, monkeypatch):
    import os

    import pad_sim.train.dataset as ds

    calls = []
    real = ds.load
    monkeypatch.setattr(ds, "load", lambda p: calls.append(p) or real(p))
    path = _log().save(tmp_path / "a.npz")
    first = ds.load_log(path)
    assert ds.load_log(path) is first and len(calls) == 1
    with pytest.raises(ValueError, match="read-only"):
        first.states[0, 0, 0] = 1.0  # shared between the split, the index and the samples
    changed = _log()
    changed.save(path)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert ds.load_log(path) is not first and len(calls) == 2
    path.write_bytes(path.read_bytes()[:100])
    for _ in range(2):  # corrupt: an error every time, never kept
        with pytest.raises(LogError, match="corrupt or truncated"):
            ds.load_log(path)
    with pytest.raises(LogError, match="no such log"):
        ds.load_log(tmp_path / "missing.npz")
