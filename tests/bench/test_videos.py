"""Videos that reach the event, and the episode artefacts the board's viewer reads, on one tiny
real run: constant velocity and sa-nmp in reactive smoke traffic (4 s highway), seeds 10 and 11.
In seed 11 both collide between two plans (constant velocity at step 31, 3.1 s; its last plan is
at 3.0 s), so a video drawn only at plans would end 0.1 s early."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from pad_sim.agents import Plan, make_agent
from pad_sim.bench import media
from pad_sim.bench import runner as R
from pad_sim.bench.board import build_board
from pad_sim.bench.suite import load_suite
from pad_sim.envs.frames import observe
from pad_sim.episode_log import load
from pad_sim.viz import LEGEND, annotate, font

AGENTS = ["constant-velocity", "sa-nmp"]
MODE = "closed-reactive"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    suite = load_suite("smoke").with_overrides(episodes=2, seed=10)
    records = R.run_benchmark(agents=AGENTS, modes=[MODE], suite=suite, out=out, videos=0,
                              progress=False, log=lambda s: None,
                              cache=tmp_path_factory.mktemp("cache"))
    assert all(r["status"] == "ok" for r in records), [r["error"] for r in records]
    return out, {r["key"]: r for r in records}


def stem(agent: str, seed: int) -> str:
    return R.media_stem(f"{agent}|{MODE}|highway|{seed}")


def first_onset(log, name: str) -> int:
    return int(np.flatnonzero(np.nan_to_num(log.event(name)) > 0)[0])


def frames_and_seconds(path) -> tuple[int, float]:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    return imageio_ffmpeg.count_frames_and_secs(str(path))


def test_failures_have_videos_by_default_and_only_they(run):
    out, records = run
    assert not media.failed(records[f"constant-velocity|{MODE}|highway|10"]["metrics"])
    failed = sorted(f"{stem(a, s)}.mp4" for a in AGENTS for s in (10, 11)
                    if media.failed(records[f"{a}|{MODE}|highway|{s}"]["metrics"]))
    assert f"{stem('constant-velocity', 11)}.mp4" in failed
    assert sorted(p.name for p in (out / "videos").iterdir()) == failed


def test_the_last_frame_is_the_collision_step(run):
    out, _ = run
    log = load(out / "episodes" / f"{stem('constant-velocity', 11)}.npz")
    hit = first_onset(log, "collision")
    assert hit == 31 and log.num_steps == 32  # the collision ends the episode at 3.1 s
    assert [int(s) for s in log.plan_steps][-1] == 30  # the last plan: 3.0 s
    frames, secs = frames_and_seconds(out / "videos" / f"{stem('constant-velocity', 11)}.mp4")
    assert frames == hit + 1  # one frame per simulation step, 0 .. 31
    assert secs == pytest.approx((hit + 1) / media.VIDEO_FPS)  # 10 fps: real time
    assert (frames - 1) * log.sim_dt_s == pytest.approx(hit * log.sim_dt_s)  # the last: 3.1 s


def test_frames_hold_the_last_plan_and_its_panel(run):
    out, _ = run
    s = stem("sa-nmp", 11)
    log = load(out / "episodes" / f"{s}.npz")
    with np.load(out / "episodes" / f"{s}{media.PLANS_SUFFIX}") as z:
        trace = media.PlanTrace()
        for k, step in enumerate(z["steps"]):
            trace.add(int(step), Plan(trajectory=z["trajectory"][k],
                                      attention=z["attention"][k].astype(np.float32)))
            trace.cost_slices[-1] = z["cost_slice"][k]
    cfg = R.env_config("highway", dict(load_suite("smoke").scenarios[0].env))
    frames = list(media.episode_frames(log, cfg, trace, agent="sa-nmp", mode=MODE,
                                       family="highway", seed=11))
    assert len(frames) == log.num_steps == first_onset(log, "collision") + 1
    assert len({f.shape for f in frames}) == 1  # one size: a video frame each
    # between plans the shown plan moves with the ego: at the plan's own step it is the plan,
    # one step later its waypoints are ~ speed * 0.1 s nearer
    traj = log.plans[0]
    assert np.allclose(media.held_plan(log, 0, 0, traj), traj, atol=1e-9)
    moved = media.held_plan(log, 0, 1, traj)
    step_m = np.hypot(*(log.states[1, 0, :2] - log.states[0, 0, :2]))
    assert np.allclose(traj[:, 0] - moved[:, 0], step_m, atol=0.05)


def test_header_of_a_reference_agent_is_whole(run):
    out, _ = run
    log = load(out / "episodes" / f"{stem('constant-velocity', 11)}.npz")
    trace = media.PlanTrace.from_log(log)
    lines = media.frame_lines(agent="constant-velocity", mode=MODE, family="highway", seed=11,
                              time_s=3.1, speed_mps=float(log.states[31, 0, 3]),
                              plan_time_s=3.0, events=media.events_so_far(log, 31))
    assert lines == ["constant-velocity | closed-reactive | highway seed 11",
                     f"t =  3.1 s | speed {log.states[31, 0, 3]:4.1f} m/s | plan made at  3.0 s",
                     "events: collision 3.1 s, collision at fault 3.1 s"]
    legend = [name for name, _ in media.frame_legend(trace, log)]
    assert legend == [*(n for n, _ in LEGEND), "vehicle hit"]  # no attention entry
    cfg = R.env_config("highway", dict(load_suite("smoke").scenarios[0].env))
    frame = next(media.episode_frames(log, cfg, trace, agent="constant-velocity", mode=MODE,
                                      family="highway", seed=11))
    f = font(13)
    assert frame.shape[1] >= max(f.getlength(t) for t in lines) + 12  # no line is cut off
    assert frame.shape[1] < 500  # no cost panel beside the scene


def test_a_learned_agent_gets_the_attention_legend():
    att = np.zeros((4, 4), dtype=np.float32)
    att[1:3, 1:3] = 1.0
    trace = media.PlanTrace()
    trace.add(0, Plan(trajectory=np.zeros((6, 3)), attention=att))
    log_like = type("L", (), {"collided_with": np.full(3, -1)})()
    assert [n for n, _ in media.frame_legend(trace, log_like)] == [
        *(n for n, _ in LEGEND), "attention (fill + outline)"]


def test_annotate_widens_to_its_text():
    scene = np.zeros((40, 40, 3), dtype=np.uint8)
    line = "constant-velocity | closed-reactive | roundabout seed 123"
    img = annotate(scene, [line], legend=LEGEND)
    assert img.shape[1] >= font(13).getlength(line) + 12 and img.shape[1] % 2 == 0
    assert img.shape[1] < 500


def test_every_closed_episode_saves_its_log_and_plans(run):
    out, _ = run
    names = sorted(p.name for p in (out / "episodes").iterdir())
    assert names == sorted(f"{stem(a, s)}{ext}" for a in AGENTS for s in (10, 11)
                           for ext in (".npz", media.PLANS_SUFFIX))
    # seed 10 runs its whole 4 s: 8 plans, at steps 0, 5, ..., 35
    with np.load(out / "episodes" / f"{stem('constant-velocity', 10)}{media.PLANS_SUFFIX}") as z:
        assert sorted(z.files) == ["steps", "trajectory"]  # no attention, no cost volume
        assert z["steps"].dtype == np.int64 and z["steps"].tolist() == list(range(0, 40, 5))
        assert z["trajectory"].shape == (8, 6, 3) and z["trajectory"].dtype == np.float32
        log = load(out / "episodes" / f"{stem('constant-velocity', 10)}.npz")
        assert np.allclose(z["trajectory"], log.plans, atol=1e-5)  # the plans driven
    with np.load(out / "episodes" / f"{stem('sa-nmp', 10)}{media.PLANS_SUFFIX}") as z:
        assert z["steps"].tolist() == list(range(0, 40, 5))
        att, cost = z["attention"], z["cost_slice"]
        assert att.dtype == np.uint8 and att.shape[0] == 8 and set(np.unique(att)) <= {0, 1}
        assert cost.dtype == np.float16 and cost.shape == (8, 160, 96)
        first_att, first_cost = att[0], cost[0]
    # known answer: the agent's first plan, replanned on the log's first frame
    log = load(out / "episodes" / f"{stem('sa-nmp', 10)}.npz")
    cfg = R.env_config("highway", dict(load_suite("smoke").scenarios[0].env))
    obs, info = observe(log, 0, cfg)
    agent = make_agent("sa-nmp")
    agent.reset(info)
    plan = agent.act(obs, info)
    assert np.array_equal(first_att, (plan.attention > 0.5).astype(np.uint8))
    np.testing.assert_allclose(first_cost.astype(np.float32),
                               plan.cost_volume[media.COST_SLICE_INDEX], rtol=2e-3, atol=1e-3)


def test_plan_trace_clips_costs_into_float16_and_skips_missing_arrays(tmp_path):
    trace = media.PlanTrace()
    cv = np.zeros((6, 2, 2))
    cv[-1, 0, 0] = 1e9  # beyond float16: clipped to its largest value, not inf
    trace.add(5, Plan(trajectory=np.ones((6, 3)), cost_volume=cv))
    trace.add(10, Plan(trajectory=np.ones((6, 3))))  # a plan without a cost volume
    with np.load(trace.save(tmp_path / "p.plans.npz")) as z:
        assert sorted(z.files) == ["steps", "trajectory"] and z["steps"].tolist() == [5, 10]
    one = media.PlanTrace()
    one.add(0, Plan(trajectory=np.ones((6, 3)), cost_volume=cv))
    assert np.isfinite(one.arrays()["cost_slice"]).all()
    assert one.arrays()["cost_slice"][0, 0, 0] == np.finfo(np.float16).max


def test_parse_videos():
    assert R.parse_videos(3) == 3 and R.parse_videos("2") == 2
    assert R.parse_videos("failures") == 0 and R.parse_videos("0") == 0
    with pytest.raises(ValueError, match="failures"):
        R.parse_videos("some")
    with pytest.raises(ValueError, match=">= 0"):
        R.parse_videos(-1)


def _chromium(url: str, tmp_path, budget_ms: int = 0) -> tuple[str, str]:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (CI installs Debian's chromium: .ci/run)")
    args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--disable-background-networking", "--disable-component-update",
            f"--user-data-dir={tmp_path / 'chromium'}", "--enable-logging=stderr", "--v=0"]
    if budget_ms:
        args.append(f"--virtual-time-budget={budget_ms}")
    proc = subprocess.run([*args, "--dump-dom", url], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, "\n".join(x for x in proc.stderr.splitlines() if ":CONSOLE" in x)


def test_the_boards_failure_video_ends_on_the_collision_in_chromium(run, tmp_path):
    """The smoke run's board, in Chromium: the failure's episode page plays a video whose
    duration Chromium reads as 3.2 s at 10 fps, so its last frame is step 31, the collision."""
    out, _ = run
    build_board(out)
    s = stem("constant-velocity", 11)
    page = out / "board" / "episodes" / f"{s}.html"
    dom, console = _chromium(page.as_uri(), tmp_path)
    assert console == "" and 'data-board-ready="1"' in dom, console
    src = re.search(r'<video[^>]*src="([^"]+)"', dom)[1]
    video = (page.parent / src).resolve()
    assert video == (out / "videos" / f"{s}.mp4").resolve()
    probe = tmp_path / "probe.html"
    probe.write_text(
        f'<video id="v" preload="metadata" src="{video.as_uri()}"></video><p id="o">none</p>'
        "<script>const v = document.getElementById('v'), o = document.getElementById('o');"
        "v.onloadedmetadata = () => { o.textContent = 'duration=' + v.duration; };"
        "v.onerror = () => { o.textContent = 'error=' + v.error.code; };</script>")
    dom, _ = _chromium(probe.as_uri(), tmp_path, budget_ms=5000)
    duration = float(re.search(r'id="o">duration=([0-9.]+)<', dom)[1])
    hit = first_onset(load(out / "episodes" / f"{s}.npz"), "collision")
    assert duration == pytest.approx((hit + 1) / media.VIDEO_FPS)  # frames 0 .. 31, 3.1 s last
