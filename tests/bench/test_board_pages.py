"""The board's episode viewer, outcome filters in the URL and per-episode histograms, on a real
tiny benchmark run (smoke suite, constant velocity and the expert, closed-reactive, 1 episode)
and in headless Chromium.

The runner keeps every closed-loop episode's log (``RUN/episodes/<stem>.npz``) and plans file
(``<stem>.plans.npz``); the expert has no attention mask or cost volume, so the fixture
replaces the expert's plans file with one of known layers (and, run on a runner that kept no
log of an episode that did not fail, gives the expert its own expert log of highway seed 0:
that same episode).
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pad_sim.bench import report
from pad_sim.bench import runner as R
from pad_sim.bench.board import build_board
from pad_sim.bench.board.episode_data import (
    PlansFileError,
    attention_png,
    episode_data,
    read_plans,
)
from pad_sim.bench.board.outcomes import bin_counts, histogram_bins, outcome_flags
from pad_sim.bench.suite import load_suite
from pad_sim.conventions import PLAN_STEPS, State
from pad_sim.episode_log import load

AGENTS = ["constant-velocity", "expert"]
MODE = "closed-reactive"
EXPERT = "expert_closed-reactive_highway_0"
CV = "constant-velocity_closed-reactive_highway_0"
ATTENTION_HW = (40, 24)


def tiny_run(out: Path, cache: Path) -> list[dict]:
    """A real smoke run (constant velocity, expert; closed-reactive; 1 episode) into ``out``,
    with its report (plots) written."""
    suite = load_suite("smoke").with_overrides(episodes=1)
    records = R.run_benchmark(agents=AGENTS, modes=[MODE], suite=suite, out=out,
                              progress=False, log=lambda s: None, cache=cache)
    report.write_report(records, report.summarise(records), out)
    return records


def give_expert_a_log(out: Path) -> Path:
    """The expert's episode log (its own expert log of highway seed 0 where the runner kept
    none) and a plans file with known layers: plan p's attention is 1 on rows 4p..4p+5, columns
    8..15 of a 40 x 24 mask; the cost slice rises from 0 (column 0) to 5 (last column)."""
    episodes = out / R.EPISODES_DIR
    episodes.mkdir(exist_ok=True)
    path = episodes / f"{EXPERT}.npz"
    if not path.exists():
        shutil.copy(out / R.LOGS_DIR / "highway-0.npz", path)
    log = load(path)
    p = len(log.plan_steps)
    attention = np.zeros((p, *ATTENTION_HW), np.uint8)
    for i in range(p):
        attention[i, 4 * i:4 * i + 6, 8:16] = 1
    h, w = 160, 96  # the default grid (0.5 m over 80 m x 48 m)
    cost = np.tile(np.linspace(0, 5, w, dtype=np.float16), (p, h, 1))
    np.savez_compressed(episodes / f"{EXPERT}.plans.npz", steps=log.plan_steps,
                        trajectory=log.plans, attention=attention, cost_slice=cost)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    records = tiny_run(out, tmp_path_factory.mktemp("cache"))
    log = load(give_expert_a_log(out))
    build_board(out)
    return out, records, log


def chromium(url: str, tmp_path: Path, *, budget_ms: int = 3000, files: bool = False
             ) -> tuple[str, list[str]]:
    """(the DOM after ``budget_ms`` of virtual time, the page's errors): what the page's error
    hook wrote on <html data-page-errors> plus every console line Chromium logged. ``files``
    (a :func:`harness` page): file:// access between files, so the harness can script the
    page it frames; the framed page's hook is read by :func:`result`."""
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (CI installs Debian's chromium: .ci/run)")
    flags = ["--allow-file-access-from-files"] if files else []
    proc = subprocess.run(
        [exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chromium'}", "--enable-logging=stderr", "--v=0",
         f"--virtual-time-budget={budget_ms}", *flags, "--dump-dom", url],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    m = re.search(r'<html[^>]*data-page-errors="([^"]*)"', proc.stdout)
    if files:
        pass
    elif m is None:
        errors.append("the page's error hook did not run")
    else:
        errors += json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    return proc.stdout, errors


def attrs(dom: str, element_id: str) -> dict[str, str]:
    """The attributes of the element with ``id`` in a DOM dump."""
    m = re.search(rf'<[a-z]+ [^>]*id="{element_id}"[^>]*>', dom)
    assert m, f"no #{element_id} in the page"
    return dict(re.findall(r'([\w-]+)="([^"]*)"', m.group(0)))


def harness(folder: Path, page: str, script: str) -> str:
    """A page beside ``page`` that frames it and, once it has loaded, runs ``script`` (which
    sees ``w`` / ``d``, the framed window and document, and ends by calling ``done(result)``:
    the result lands as JSON in <pre id="result">)."""
    path = folder / "harness.html"
    path.write_text(
        "<!doctype html><html><body><pre id='result'></pre>"
        f"<iframe id='f' src='{page}' width='900' height='700'></iframe><script>\n"
        "function done(r) {\n"
        "  r.pageErrors = JSON.parse(document.getElementById('f').contentDocument"
        ".documentElement.getAttribute('data-page-errors'));\n"
        "  document.getElementById('result').textContent = JSON.stringify(r);\n}\n"
        "document.getElementById('f').addEventListener('load', function () {\n"
        "  const w = document.getElementById('f').contentWindow, d = w.document;\n"
        "  try {\n" + script + "\n  } catch (e) { done({error: String(e)}); }\n});\n"
        "</script></body></html>")
    return path.as_uri()


def result(dom: str) -> dict:
    m = re.search(r'<pre id="result">(.*?)</pre>', dom, re.S)
    assert m and m.group(1), "the harness wrote no result"
    out = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&")
                     .replace("&lt;", "<").replace("&gt;", ">"))
    assert "error" not in out, out
    assert out.pop("pageErrors") == [], out
    return out


# --- the data, no browser -----------------------------------------------------------------
def test_episode_data_known_answers(make_log, track):
    n = 41
    crash = np.zeros(n)
    crash[35:] = 1.0
    ego = track(0.0, 0.0, np.pi / 2, 10.0, n)  # north at 10 m/s
    log = make_log([ego, track(0.0, 60.0, -np.pi / 2, 10.0, n)],
                   events={"collision": crash, "lane_violation": np.eye(n)[40]})
    plans = np.zeros_like(log.plans)
    plans[:, :, 0] = 5.0 * np.arange(1, PLAN_STEPS + 1)  # 5 m per waypoint, straight ahead
    log = type(log)(**{**log.__dict__, "plans": plans,
                       "collided_with": np.where(crash > 0, 1, -1).astype(np.int64)})
    d = episode_data(log)
    assert d["steps"] == 41 and d["dt_s"] == 0.1 and d["plan_every"] == 5
    e = d["vehicles"][0]
    assert e["id"] == 0 and e["length"] == 4.5 and e["width"] == 2.0
    assert e["x"][20] == 0.0 and e["y"][20] == pytest.approx(20.0) and e["v"][20] == 10.0
    assert d["vehicles"][1]["y"][10] == pytest.approx(50.0)
    # plan 2 was made at step 10 (ego at y = 10 heading north): waypoints at y = 15 .. 40
    assert d["plans"]["steps"][2] == 10
    world = np.array(d["plans"]["world"][2])
    np.testing.assert_allclose(world[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(world[:, 1], 10.0 + 5.0 * np.arange(1, 7))
    np.testing.assert_allclose(world[:, 2], np.pi / 2, atol=1e-3)
    assert d["events"]["collision"] == [[35, 40]] and d["events"]["lane_violation"] == [[40, 40]]
    assert d["events"]["off_road"] == [] and d["hit"]["35"] == 1 and "34" not in d["hit"]
    assert len(d["map"]["lanes"]) == 2 and d["layers"] is None


def test_plans_file_checks_and_attention_png(tmp_path):
    bad = tmp_path / "bad.plans.npz"
    np.savez(bad, steps=np.arange(3), attention=np.zeros((2, 4, 4), np.uint8))
    with pytest.raises(PlansFileError, match="'attention' has shape"):
        read_plans(bad)
    (tmp_path / "junk.plans.npz").write_bytes(b"not a zip")
    with pytest.raises(PlansFileError, match="unreadable"):
        read_plans(tmp_path / "junk.plans.npz")
    mask = np.zeros((4, 6), np.uint8)
    mask[1, 2] = 1
    url = attention_png(mask)
    img = np.array(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    assert img.shape == (4, 6, 4) and img[1, 2, 3] == 153 and img[..., 3].sum() == 153


def test_outcome_flags():
    def rec(mode="closed-reactive", status="ok", **m):
        return {"mode": mode, "status": status, "metrics": m}

    assert outcome_flags(rec(collision=0.0, off_road=0.0, progress_ratio=0.9)) == ["ok"]
    assert outcome_flags(rec(collision=1.0, collision_at_fault=1.0)) == ["collided", "at-fault"]
    assert outcome_flags(rec(collision=0.0, off_road=1.0, progress_ratio=0.1)) == ["off-road"]
    assert outcome_flags(rec(collision=0.0, progress_ratio=0.1)) == ["stalled"]
    assert outcome_flags(rec(mode="open", collision=0.0, progress_ratio=0.1)) == ["ok"]
    assert outcome_flags(rec(status="failed")) == ["failed"]


# --- the pages in Chromium ----------------------------------------------------------------
def test_the_scrubber_step_is_the_frame_drawn(run, tmp_path):
    out, _, log = run
    page = (out / "board" / "episodes" / f"{EXPERT}.html")
    states = {}
    for k in (0, 20, 9999):
        dom, errors = chromium(page.as_uri() + f"?step={k}", tmp_path)
        assert errors == [], errors
        states[k] = attrs(dom, "viewer")
    last = log.num_steps - 1
    for k, want in ((0, 0), (20, 20), (9999, last)):
        s = states[k]
        assert s["data-viewer-ready"] == "1" and s["data-step"] == str(want)
        ego = log.states[want, 0]
        assert s["data-ego"] == f"{ego[State.X]:.2f},{ego[State.Y]:.2f}"
        plan = int(np.flatnonzero(log.plan_steps <= want)[-1])
        assert s["data-plan"] == str(plan) and s["data-layer"] == str(plan)
    assert len({s["data-checksum"] for s in states.values()}) == 3  # three different frames


def test_the_viewer_controls(run, tmp_path):
    out, _, log = run
    script = """
  const v = d.getElementById("viewer");
  const st = function () { return Number(v.getAttribute("data-step")); };
  const key = function (k, shift) {
    d.dispatchEvent(new w.KeyboardEvent("keydown", {key: k, shiftKey: !!shift, bubbles: true}));
  };
  const r = {};
  key("ArrowRight"); key("ArrowRight"); key("ArrowRight"); r.keys = st();
  d.getElementById("next").click(); r.next = st();
  d.getElementById("prev").click(); r.prev = st();
  key("End"); r.end = st(); key("Home"); r.home = st();
  key("ArrowRight", true); r.shift = st(); r.url = w.location.search;
  const s = d.getElementById("scrubber"); s.value = "7"; s.dispatchEvent(new w.Event("input"));
  r.scrubbed = st();
  const before = v.getAttribute("data-checksum");
  d.getElementById("show-attention").click();
  r.attentionOff = v.getAttribute("data-checksum") !== before;
  d.getElementById("show-attention").click();
  r.attentionOn = v.getAttribute("data-checksum") === before;
  key("Home"); d.getElementById("play").click(); r.playing = v.getAttribute("data-playing");
  setTimeout(function () { r.played = st(); d.getElementById("play").click();
                           r.paused = v.getAttribute("data-playing"); done(r); }, 1000);
"""
    url = harness(out / "board" / "episodes", f"{EXPERT}.html?step=0", script)
    dom, errors = chromium(url, tmp_path, budget_ms=5000, files=True)
    assert errors == [], errors
    r = result(dom)
    last = log.num_steps - 1
    assert (r["keys"], r["next"], r["prev"], r["end"], r["home"], r["shift"], r["scrubbed"]) \
        == (3, 4, 3, last, 0, 10, 7)
    assert "step=10" in r["url"]  # the step is kept in the address
    assert r["attentionOff"] and r["attentionOn"]
    assert r["playing"] == "1" and r["paused"] == "0"
    assert 8 <= r["played"] <= 12, r  # 1 s of play at 10 Hz


def test_an_episode_without_a_log_says_so(run, tmp_path):
    out, records, _ = run
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(out / "records.jsonl", bare / "records.jsonl")
    (bare / "episodes").mkdir()
    (bare / "episodes" / f"{EXPERT}.npz").write_bytes(b"truncated")
    build_board(bare)
    for stem, why in ((CV, "is not in the run folder"), (EXPERT, "could not be read")):
        dom, errors = chromium((bare / "board" / "episodes" / f"{stem}.html").as_uri(), tmp_path)
        assert errors == [], (stem, errors)
        assert 'class="muted no-log"' in dom and why in dom and 'id="viewer"' not in dom, stem
        assert 'data-board-ready="1"' in dom


def test_index_filters_live_in_the_url_and_histograms_count(run, tmp_path):
    out, records, _ = run
    index = out / "board" / "index.html"
    bins = {b["metric"]: b["edges"] for b in histogram_bins(records)}
    assert "progress_ratio" in bins and "min_ttc_s" in bins
    expert = next(r for r in records if r["agent"] == "expert")
    dom, errors = chromium(index.as_uri() + "?agent=expert&outcome=ok", tmp_path)
    assert errors == [], errors
    assert attrs(dom, "hist-count") and re.search(r'id="hist-count">1<', dom)
    for metric in ("progress_ratio", "min_ttc_s"):
        fig = re.search(rf'<figure class="hist" data-metric="{metric}"[^>]*>', dom).group(0)
        want = bin_counts([expert["metrics"][metric]], bins[metric])
        assert f'data-counts="{",".join(map(str, want))}"' in fig and 'data-n="1"' in fig
    assert re.search(r'name="agent"[^>]*data-value="expert"', dom)
    n_collided = sum("collided" in outcome_flags(r) for r in records)
    dom, errors = chromium(index.as_uri() + "?outcome=collided", tmp_path)
    assert errors == [] and re.search(rf'id="hist-count">{n_collided}<', dom)
    # the episodes page reads the same query
    dom, errors = chromium((out / "board" / "episodes.html").as_uri() + "?outcome=ok&agent="
                           "constant-velocity", tmp_path)
    assert errors == [], errors
    rows = re.findall(r'<tr data-agent="([^"]+)"[^>]*data-key="[^"]+"([^>]*)>', dom)
    shown = [a for a, rest in rows if "hidden" not in rest]
    ok_cv = [r for r in records if r["agent"] == "constant-velocity"
             and outcome_flags(r) == ["ok"]]
    assert len(shown) == len(ok_cv) and set(shown) <= {"constant-velocity"}
    # choosing a filter writes it into the address and into the links to the other page
    script = """
  const s = d.querySelector("select[name=agent]"); s.value = "constant-velocity";
  s.dispatchEvent(new w.Event("change"));
  const o = d.querySelector("select[name=outcome]"); o.value = "stalled";
  o.dispatchEvent(new w.Event("change"));
  const link = d.querySelector("a.keep-filters[href*=episodes]").getAttribute("href");
  done({url: w.location.search, link: link, n: d.getElementById("hist-count").textContent});
"""
    dom, errors = chromium(harness(out / "board", "index.html", script), tmp_path, files=True)
    assert errors == [], errors
    r = result(dom)
    assert r["url"] == "?agent=constant-velocity&outcome=stalled"
    assert r["link"] == "episodes.html?agent=constant-velocity&outcome=stalled"
    assert r["n"] == str(sum(r_["agent"] == "constant-velocity" and "stalled" in
                             outcome_flags(r_) for r_ in records))


def test_pages_have_no_errors(run, tmp_path):
    out, *_ = run
    for page in ("index.html", "episodes.html", "gallery.html", "compare.html",
                 f"episodes/{CV}.html"):
        dom, errors = chromium((out / "board" / page).as_uri(), tmp_path)
        assert errors == [] and 'data-board-ready="1"' in dom, (page, errors)


def test_the_page_error_hook_reports(tmp_path):
    """The error checks above would catch a broken page: the hook and the console both see it."""
    out = tmp_path / "b"
    out.mkdir()
    (out / "records.jsonl").write_text("")
    build_board(out)
    page = out / "board" / "episodes.html"
    page.write_text(page.read_text().replace("</body>", "<script>undefinedFn();</script></body>"))
    _, errors = chromium(page.as_uri(), tmp_path)
    assert any("undefinedFn" in e for e in errors), errors
