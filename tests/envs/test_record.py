"""The expert-log recorder: perturbed starts, per-seed variation, resume, workers."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from replay_helpers import replay_plans

import pad_sim  # noqa: F401
from pad_sim.conventions import State
from pad_sim.envs import record, recorder
from pad_sim.envs.config import EgoPerturbation, make_config
from pad_sim.envs.pad_env import PadEnv
from pad_sim.episode_log import load

ARRAYS = ("states", "valid", "plans", "plan_steps", "events", "collided_with")
PERTURB = dict(recorder.PERTURBATION)
RECOVERY_SEED = 1098
"""A highway seed with a hard perturbed start: 1.13 m left of the lane centre, 0.14 rad off the
lane's heading (counter-clockwise), 0.55 x the start speed (picked among 1040-1099 for large
offsets in all three)."""


def same_log(a, b) -> bool:
    return (all(np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True) for k in ARRAYS)
            and a.meta == b.meta)


def test_same_seed_same_perturbation_and_the_env_state_shows_it(small):
    plain = PadEnv("highway", **small())
    plain.reset(seed=7)
    ref = plain.episode_log()
    envs = [PadEnv("highway", ego_perturbation=PERTURB, **small()) for _ in range(2)]
    logs = []
    for env in envs:
        env.reset(seed=7)
        logs.append(env.episode_log())
    p = logs[0].meta["perturbation"]
    assert p == logs[1].meta["perturbation"]
    assert np.array_equal(logs[0].states, logs[1].states, equal_nan=True)
    assert abs(p["lateral_m"]) <= 1.2 and abs(p["heading_rad"]) <= 0.15
    assert 0.5 <= p["speed_scale"] <= 1.3
    other = PadEnv("highway", ego_perturbation=PERTURB, **small())
    other.reset(seed=8)
    assert other.episode_log().meta["perturbation"] != p
    # the logged start, highway-env's vehicle and the scene all show the perturbed ego
    e0, e1 = ref.states[0, 0], logs[0].states[0, 0]
    assert e1[State.Y] - e0[State.Y] == pytest.approx(p["lateral_m"], abs=1e-9)  # lanes along +x
    assert e1[State.HEADING] - e0[State.HEADING] == pytest.approx(p["heading_rad"], abs=1e-12)
    assert e1[State.SPEED] == pytest.approx(e0[State.SPEED] * p["speed_scale"])
    ego = envs[0]._scenario.ego
    assert np.allclose([ego.position[0], -ego.position[1], -ego.heading, ego.speed],
                       e1[[State.X, State.Y, State.HEADING, State.SPEED]])
    assert np.array_equal(envs[0].episode_log().scene(0).ego, e1)
    assert ego.lane_index == plain._scenario.ego.lane_index
    # the traffic is the unperturbed episode's (the perturbation has its own random stream)
    assert np.array_equal(logs[0].states[0, 1:], ref.states[0, 1:], equal_nan=True)
    assert "perturbation" not in ref.meta


def test_a_start_that_would_cross_the_road_edge_is_pulled_back(small):
    # every seed: the perturbed box stays on the road, off solid lines and off other cars
    halved = 0
    for scenario in ("highway", "merge", "roundabout"):
        for seed in range(1040, 1046):
            env = PadEnv(scenario, ego_perturbation=dict(PERTURB, lateral_m=2.0), **small())
            env.reset(seed=seed)
            log = env.episode_log()
            # no collision, at-fault collision, lane violation or off-road at the start
            assert not log.events[0, :4].any(), (scenario, seed)
            halved += log.meta["perturbation"]["halvings"] > 0
    assert halved  # some starts needed it


def test_expert_recovers_from_a_perturbed_start(tmp_path, small):
    s = recorder.record("highway", [RECOVERY_SEED], tmp_path, perturb_share=1.0, duration_s=4.0,
                      **small())
    assert s["written"] == 1 and s["perturbed_episodes"] == 1
    log = load(tmp_path / f"highway_{RECOVERY_SEED:05d}.npz")
    p = log.meta["perturbation"]
    assert abs(p["lateral_m"]) > 1.0 and abs(p["heading_rad"]) > 0.1  # a real perturbation
    assert p["speed_scale"] < 0.6
    ego = log.states[:, 0]
    off = np.abs((-ego[:, State.Y] + 2.0) % 4.0 - 2.0)  # to the nearest lane centre (y = -4k)
    assert off[0] > 1.0
    after = slice(30, None)  # from 3 s on
    assert off[after].max() < 0.5 and np.abs(ego[after, State.HEADING]).max() < 0.05
    for name in ("collision", "off_road", "lane_violation"):
        assert not log.event(name).any(), name


def test_perturbed_log_replays_exactly(tmp_path, small):
    recorder.record("merge", [3], tmp_path, perturb_share=1.0, duration_s=2.0, **small())
    log = load(tmp_path / "merge_00003.npz")
    assert "perturbation" in log.meta
    _, rep = replay_plans(log, "merge", **small())
    assert np.array_equal(rep.states, log.states[: rep.num_steps], equal_nan=True)


def test_unperturbed_seeds_are_recorded_as_without_the_option(tmp_path, small):
    seeds = [1042, 1043]
    picked = [s for s in seeds if recorder.perturbed(s, 0.5, "highway")]
    assert picked == [1043]  # one of each kind
    recorder.record("highway", seeds, tmp_path / "plain", duration_s=1.0, **small())
    recorder.record("highway", seeds, tmp_path / "mixed", perturb_share=0.5, duration_s=1.0,
                  **small())
    for s in seeds:
        a = load(tmp_path / "plain" / f"highway_{s:05d}.npz")
        b = load(tmp_path / "mixed" / f"highway_{s:05d}.npz")
        if s in picked:
            assert "perturbation" in b.meta
            assert np.array_equal(a.states[0, 1:], b.states[0, 1:], equal_nan=True)
            assert not np.array_equal(a.states[0, 0], b.states[0, 0])
        else:
            assert same_log(a, b)
    # an explicit all-default perturbation is no perturbation
    c = recorder.record_episode("highway", 1042, duration_s=1.0, ego_perturbation={}, **small())
    c = load(c.save(tmp_path / "c.npz"))
    assert same_log(c, load(tmp_path / "plain" / "highway_01042.npz"))


def test_resume_skips_existing_logs_and_rerecords_a_corrupt_one(tmp_path, small):
    kw = dict(duration_s=1.0, **small())
    first = recorder.record("highway", [1, 2], tmp_path, **kw)
    assert first["recorded_now"] == 2
    p1, p2 = tmp_path / "highway_00001.npz", tmp_path / "highway_00002.npz"
    bytes1, mtime1 = p1.read_bytes(), p1.stat().st_mtime_ns
    p2.write_bytes(p2.read_bytes()[:500])  # a truncated file
    (tmp_path / ".highway_00002.npz.123.part").write_bytes(b"x")  # a killed run's temp file
    # a marker: seed 3's expert collided in an earlier run (same settings): not redone
    marker = recorder.marker_path(tmp_path, "highway", 3)
    task = recorder.SeedTask("highway", 3, dict(kw), str(tmp_path))
    outcome = {"collision": True, "off_road": False, "lane_violation": False,
               "route_complete": False, "steps": 4, "frames": 0, "perturbed": False}
    marker.write_text(json.dumps({"config": recorder.expected_config(task), "outcome": outcome}))
    again = recorder.record("highway", [1, 2, 3], tmp_path, **kw)
    assert p1.read_bytes() == bytes1 and p1.stat().st_mtime_ns == mtime1  # skipped
    assert load(p2).meta["seed"] == 2  # re-recorded
    assert again["recorded_now"] == 1 and again["skipped_existing"] == 2
    assert again["seeds"] == 3 and again["written"] == 2  # counts over all seeds of the command
    assert again["left_out_seeds"] == [3] and again["frames"] == first["frames"]
    assert json.loads((tmp_path / "record_highway.json").read_text()) == again
    assert not list(tmp_path.glob(".*part*"))


def test_a_folder_recorded_with_other_settings_is_refused(tmp_path, small):
    recorder.record("highway", [1], tmp_path, duration_s=1.0, **small())
    with pytest.raises(ValueError, match=r"other settings \(duration_s: 1.0 in the file, 1.5"):
        recorder.record("highway", [1], tmp_path, duration_s=1.5, **small())


def test_two_workers_write_the_same_files_as_one(tmp_path, small):
    assert [recorder.perturbed(s, 0.5, "merge") for s in (7, 8)] == [True, False]
    args = ["--scenario", "merge", "--seeds", "7,8", "--set", "duration_s=2",
            "--set", "grid=" + json.dumps(small()["grid"]),
            "--set", "lidar=" + json.dumps(small()["lidar"]), "--perturb-share", "0.5",
            "--vary", "vehicles_count=3:8", "--no-progress"]
    record.main([*args, "--out", str(tmp_path / "w1"), "--workers", "1"])
    record.main([*args, "--out", str(tmp_path / "w2"), "--workers", "2"])
    for s in (7, 8):
        a = tmp_path / "w1" / f"merge_{s:05d}.npz"
        b = tmp_path / "w2" / f"merge_{s:05d}.npz"
        assert a.read_bytes() == b.read_bytes()
    s1, s2 = (json.loads((tmp_path / w / "record_merge.json").read_text()) for w in ("w1", "w2"))
    for k in ("wall_s", "workers"):
        s1.pop(k), s2.pop(k)
    assert s1 == s2


def test_killed_recorder_loses_at_most_the_episode_in_flight(tmp_path, small):
    cmd = [sys.executable, "-m", "pad_sim.envs.record", "--scenario", "highway", "--seeds",
           "1:5", "--out", str(tmp_path), "--set", "duration_s=1.5", "--no-progress",
           "--set", "grid=" + json.dumps(small()["grid"]),
           "--set", "lidar=" + json.dumps(small()["lidar"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob("highway_*.npz")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    kept = {p.name: p.read_bytes() for p in tmp_path.glob("highway_*.npz")}
    assert kept and len(kept) < 4
    for name in kept:
        load(tmp_path / name)  # every file left behind is whole
    s = recorder.record("highway", list(range(1, 5)), tmp_path, duration_s=1.5, **small())
    assert s["written"] == 4 and s["skipped_existing"] == len(kept)
    assert all((tmp_path / n).read_bytes() == b for n, b in kept.items())


def test_vary_draws_per_seed_deterministically():
    plan = recorder.Plan("highway", {"duration_s": 20},
                       (recorder.Vary.parse("vehicles_count=10:12"),
                        recorder.Vary.parse("density=0.7:1.6"),
                        recorder.Vary.parse("drivers.aggressive=0:0.6"),
                        recorder.Vary.parse("lanes_count=3,4")))
    draws = [plan.seed_overrides(s) for s in range(1040, 1100)]
    assert draws == [plan.seed_overrides(s) for s in range(1040, 1100)]
    assert {d["vehicles_count"] for d in draws} == {10, 11, 12}  # integer ends included
    assert {d["lanes_count"] for d in draws} == {3, 4}
    assert all(0.7 <= d["density"] <= 1.6 and d["duration_s"] == 20 for d in draws)
    cfg = make_config("highway", **draws[0])
    assert cfg.drivers.aggressive == draws[0]["drivers"]["aggressive"]
    assert cfg.drivers.idm == 0.6  # the preset's other weights stay
    # a seed's draws differ between families
    other = recorder.Plan("merge", {"duration_s": 20}, plan.vary[:3])
    assert other.seed_overrides(1040)["density"] != draws[0]["density"]
    # one key's draws do not depend on which other keys vary
    alone = recorder.Plan("highway", {}, (recorder.Vary.parse("density=0.7:1.6"),))
    assert [alone.seed_overrides(s)["density"] for s in range(1040, 1100)] == \
        [d["density"] for d in draws]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"ego_perturbation": {"lateral_m": -1}}, r"EgoPerturbation\.lateral_m must be in \[0, 2\]"),
    ({"ego_perturbation": {"heading_rad": "x"}}, r"EgoPerturbation\.heading_rad must be a"),
    ({"ego_perturbation": {"speed_scale_min": 1.5, "speed_scale_max": 1.2}},
     "speed_scale_min=1.5, speed_scale_max=1.2"),
    ({"ego_perturbation": {"lateral": 1}}, r"EnvConfig\.ego_perturbation: unknown config key"),
])
def test_bad_perturbation_values_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_config("highway", **kwargs)


@pytest.mark.parametrize(("argv", "message"), [
    (["--set", "ego_perturbation.lateral_m=5"], r"EgoPerturbation\.lateral_m must be in"),
    (["--perturb-share", "2"], r"--perturb-share must be in \[0, 1\], got 2\.0"),
    (["--vary", "density=2:1"], "--vary must look like KEY=LO:HI"),
    (["--vary", "density=-1:2"], r"--vary density: -1 is not a valid value: EnvConfig\.density"),
    (["--vary", "densty=1:2"], r"unknown config key\(s\) \['densty'\]"),
    (["--workers", "0"], "--workers must be an integer >= 1"),
])
def test_bad_cli_values_fail_with_a_clear_message(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        record.main(["--scenario", "highway", "--seeds", "1", "--out", str(tmp_path), *argv])
    assert e.value.code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not list(tmp_path.glob("*.npz"))


def test_frame_count_is_the_datasets(tmp_path, small):
    pytest.importorskip("torch")
    from pad_sim.train.dataset import frame_steps  # lazy: torch (importorskip above)

    recorder.record("roundabout", [1], tmp_path, duration_s=4.5, **small())
    log = load(tmp_path / "roundabout_00001.npz")
    assert recorder.frame_count(log) == len(frame_steps(log)) == 4  # steps 0, 5, 10, 15
    assert EgoPerturbation().enabled is False
