"""Videos, the failure gallery, the expert-log cache and the HTML results board, on one smoke
run (real PAD-v0, 4 s episodes), and the board loaded in headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from pad_sim.bench import media, report
from pad_sim.bench import runner as R
from pad_sim.bench.board import build_board
from pad_sim.bench.suite import load_suite
from pad_sim.envs.config import make_config

AGENTS = ["constant-velocity", "sa-nmp"]
MODES = ["open", "closed-nonreactive", "closed-reactive"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cache = tmp_path_factory.mktemp("cache")
    suite = load_suite("smoke").with_overrides(episodes=1)
    records = R.run_benchmark(agents=AGENTS, modes=MODES, suite=suite, out=out, videos=1,
                              progress=False, log=lambda s: None, cache=cache)
    report.write_report(records, report.summarise(records), out)
    build_board(out)
    return out, cache, suite, records


def ffmpeg_info(path) -> str:
    proc = subprocess.run([media.ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                          capture_output=True, text=True)
    return proc.stderr


def test_an_mp4_per_requested_agent_and_closed_mode(run):
    out, *_ = run
    videos = sorted(p.name for p in (out / "videos").iterdir())
    assert videos == sorted(f"{a}_{m}_highway_0.mp4" for a in AGENTS for m in MODES[1:])
    info = ffmpeg_info(out / "videos" / "sa-nmp_closed-reactive_highway_0.mp4")
    assert "Video: h264" in info and "yuv420p" in info, info


def test_records_carry_divergence_and_timeline(run):
    *_, records = run
    by = {r["key"]: r for r in records}
    nr = by["sa-nmp|closed-nonreactive|highway|0"]
    assert nr["metrics"]["traffic_divergence_max_m"] == 0.0  # replay: the log itself
    rr = by["sa-nmp|closed-reactive|highway|0"]
    assert rr["metrics"]["traffic_departed_share"] is not None
    tl = rr["timeline"]
    assert tl["plan_dt_s"] == pytest.approx(0.5) and len(tl["speed_mps"]) == 8  # 4 s
    assert "timeline" not in by["sa-nmp|open|highway|0"]


def test_expert_logs_come_from_the_cache_the_second_time(run, tmp_path, monkeypatch):
    out, cache, suite, _ = run
    assert len(list((cache / "expert-logs").glob("highway-0-*.npz"))) == 1

    def no_recording(*a, **k):
        raise AssertionError("recorded although cached")

    monkeypatch.setattr(R, "record_expert_log", no_recording)
    records = R.run_benchmark(agents=["constant-velocity"], modes=["open"], suite=suite,
                              out=tmp_path, progress=False, log=lambda s: None, cache=cache)
    assert [r["status"] for r in records] == ["ok"], records[0]["error"]
    assert (tmp_path / "logs" / "highway-0.npz").exists()


def test_video_selection():
    suite = load_suite("default").with_overrides(episodes=2)
    tasks = R.plan_jobs(["expert", "constant-velocity"], MODES, suite)  # agents the runner knows
    keys = R._video_keys(tasks, 2)
    # every agent and closed mode gets its own two: seed 0 of the first two scenarios
    assert len(keys) == 2 * 2 * 2
    assert {k.split("|", 2)[2] for k in keys} == {"highway|0", "merge|0"}
    assert not any("|open|" in k for k in keys)


def chromium_dump(path, tmp_path) -> tuple[str, str]:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (CI installs Debian's chromium: .ci/run)")
    proc = subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chromium'}", "--enable-logging=stderr", "--v=0",
         "--dump-dom", path.as_uri()], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    return proc.stdout, "\n".join(console)


def test_chromium_sees_console_errors(tmp_path):
    """The console check below would catch a broken script."""
    page = tmp_path / "bad.html"
    page.write_text("<html><body><script>undefinedFunction();</script></body></html>")
    _, console = chromium_dump(page, tmp_path)
    assert "Uncaught ReferenceError" in console


def test_board_in_headless_chromium(run, tmp_path):
    out, *_ = run
    dom, console = chromium_dump(out / "board" / "index.html", tmp_path)
    assert console == "", console
    assert 'data-board-ready="1"' in dom  # the page's script ran to its end
    summary = dom.split('id="summary"', 1)[1].split("</table>", 1)[0]
    shown = re.findall(r"<tr ([^>]*)>", summary.split("<tbody>", 1)[1])
    shown = [a for a in shown if "hidden" not in a]
    pairs = sorted(re.search(r'data-agent="([^"]+)" data-mode="([^"]+)"', a).groups()
                   for a in shown)
    assert pairs == sorted((a, m) for a in AGENTS for m in MODES)  # one row per agent and mode
    for page in ("episodes.html", "gallery.html", "compare.html",
                 "episodes/sa-nmp_closed-reactive_highway_0.html",
                 "compare/closed-reactive_highway_0.html"):
        dom, console = chromium_dump(out / "board" / page, tmp_path)
        assert console == "" and 'data-board-ready="1"' in dom, (page, console)
    episode = (out / "board" / "episodes" / "sa-nmp_closed-reactive_highway_0.html").read_text()
    assert "../../videos/sa-nmp_closed-reactive_highway_0.mp4" in episode and "<svg" in episode
    assert "cdn" not in episode.lower() and "http://" not in episode.replace(
        'xmlns="http://www.w3.org/2000/svg"', "")


def test_failure_strip_and_gallery(tmp_path, make_log, track):
    crash = np.zeros(41)
    crash[35:] = 1.0
    log = make_log([track(0.0, 0.0, 0.0, 10.0, 41), track(60.0, 0.0, np.pi, 10.0, 41)],
                   events={"collision": crash, "collision_at_fault": crash})
    log = type(log)(**{**log.__dict__, "collided_with": np.where(crash > 0, 1, -1)})
    cfg = make_config("highway", lidar={"azimuth_beams": 64})
    assert media.strip_steps(log) == [10, 15, 20, 25, 30, 35, 40]  # the last 3 s and the end
    strip = media.failure_strip(log, cfg, title="test")
    assert strip.ndim == 3 and strip.shape[1] > 6 * strip.shape[0] // 3
    assert (np.abs(strip.astype(int) - (255, 0, 0)).sum(-1) == 0).any()  # the hit vehicle
    tl = media.timeline(log)
    assert tl["collided_with"] == 1
    assert {"event": "collision", "start_s": 3.5, "end_s": 4.0} in tl["events"]
    stem = "a_closed-reactive_highway_0"
    media.save_png(strip, tmp_path / "gallery" / f"{stem}.png")
    rec = {"key": "a|closed-reactive|highway|0", "agent": "a", "mode": "closed-reactive",
           "scenario": "highway", "family": "highway", "seed": 0, "status": "ok",
           "metrics": {"collision": 1.0, "collision_at_fault": 1.0, "off_road": 0.0}}
    entries = report.gallery_entries([rec], tmp_path)
    assert entries[0]["strip"] == f"gallery/{stem}.png" and entries[0]["video"] is None
    text = "\n".join(report.gallery_lines(entries))
    assert f"![{stem}](gallery/{stem}.png)" in text and "collision, at fault" in text
