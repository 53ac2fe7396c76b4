"""The README's contract: at most 250 lines, its two commands verbatim, and every relative link in
the README and docs/*.md pointing at a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 250

INSTALL = ('python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && '
           'pip install -e ".[dev,ray]"')
COMMANDS = (
    f"{INSTALL} && python -m pad_sim.bench --agent sa-nmp",  # the main job on built-in defaults
    f"{INSTALL} && python -m pytest -q -x",  # the tests (.ci/run runs this one)
)

# docs/training.md is another engineer's page; it still links the deleted docs/results/ pages
# (their text is at the archive commit: docs/archive.md). Listed here until its owner moves
# those links; test_link_exceptions_are_still_needed fails once they resolve.
LINK_EXCEPTIONS: set[str] = set()

LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)|!\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def relative_links(page: Path) -> list[str]:
    """The relative link targets of a Markdown page (outside code fences), without #anchors."""
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    targets = [a or b for a, b in LINK.findall(text)]
    out = []
    for target in targets:
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # http:, mailto:, in-page anchors
        out.append(target.split("#", 1)[0])
    return out


def broken_links(page: Path) -> list[str]:
    return [t for t in relative_links(page) if not (page.parent / t).exists()]


def pages() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def test_readme_is_at_most_250_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines (at most {MAX_LINES})"


def test_readme_has_the_two_commands():
    text = README.read_text(encoding="utf-8")
    for command in COMMANDS:
        assert command in text, f"README.md lacks the command: {command}"


def test_ci_runs_the_readme_test_command():
    assert "python -m pytest -q -x" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_relative_links_resolve():
    bad = {}
    for page in pages():
        rel = page.relative_to(ROOT).as_posix()
        if rel in LINK_EXCEPTIONS:
            continue
        if broken := broken_links(page):
            bad[rel] = broken
    assert not bad, f"relative links to missing files: {bad}"


def test_link_exceptions_are_still_needed():
    for rel in LINK_EXCEPTIONS:
        assert broken_links(ROOT / rel), f"{rel} has no broken link now: drop its exception"


def test_link_check_sees_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("x")
    page.write_text("[ok](there.md#a) [gone](missing.md) [web](https://x.org) [in](#here)\n"
                    "![img](img/none.png)\n```\n[in code](nothere.md)\n```\n")
    assert broken_links(page) == ["missing.md", "img/none.png"]


RESULTS_RECORDS = "benchmarks/results/v7-test-uni/records.jsonl.gz"
OLD_NAME = "{}+forecast10o1+map10m0@v7"  # how these records name the spec NAME-driving


def test_results_table_comes_from_its_record_file():
    """The README's results table names its record file, and its open-loop L2 at 3 s,
    reactive at-fault and reactive progress columns are those records' means."""
    from pad_sim.bench.records import read_records

    text = README.read_text(encoding="utf-8")
    assert RESULTS_RECORDS in text and (ROOT / RESULTS_RECORDS).exists()
    rows = {}
    for line in text.splitlines():
        m = re.match(r"^\| `([a-z-]+)` \| ([\d.]+) \[[^]]*\] \| [\d.]+ \| (?:\*\*)?([\d.]+)", line)
        if m:
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[m.group(1)] = (float(m.group(2)), float(m.group(3)), float(cells[5]))
    assert {"constant-velocity", "sa-nmp-driving", "dense-driving"} <= set(rows)
    sums: dict[str, list[float]] = {}
    for r in read_records(ROOT / RESULTS_RECORDS.removesuffix(".gz")):
        if r["status"] != "ok":
            continue
        s = sums.setdefault(r["agent"], [0.0, 0.0, 0.0, 0.0, 0.0])
        m = r["metrics"]
        if r["mode"] == "open":
            s[0] += m["l2_3s"] * m["frames"]
            s[1] += m["frames"]
        elif r["mode"] == "closed-reactive":
            s[2] += m["collision_at_fault"]
            s[3] += m["progress_ratio"]
            s[4] += 1
    for name, (l2, at_fault, progress) in rows.items():
        agent = name if name == "constant-velocity" else OLD_NAME.format(name[: -len("-driving")])
        s = sums[agent]
        assert round(s[0] / s[1], 2) == l2, name
        assert round(s[2] / s[4], 3) == at_fault, name
        assert round(s[3] / s[4], 3) == progress, name
