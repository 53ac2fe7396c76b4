"""Bad command-line arguments fail at once (status 2, one line on stderr naming the problem and
its fix) and leave nothing behind: no OUT folder, no OUT/run.json."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pad_sim.agents.registry import AGENTS, register_agent
from pad_sim.bench.cli import BenchArgs, check_agents_build, parse_args, resume_command
from pad_sim.bench.suite import suite_names
from pad_sim.config import REPO_ROOT, data_dir

ERROR = "python -m pad_sim.bench: error: "


def run_cli(*args: str, cwd: Path = REPO_ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pad_sim.bench", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def one_line_error(p: subprocess.CompletedProcess) -> str:
    """The refusal's only stderr line (status 2, nothing on stdout)."""
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(ERROR), p.stderr
    assert p.stdout == ""
    return lines[0]


def tree(root: Path) -> dict[str, bytes]:
    return {str(q.relative_to(root)): (q.read_bytes() if q.is_file() else b"/")
            for q in sorted(root.rglob("*"))}


@pytest.mark.parametrize("args,needle", [
    (["--agent", "no-such-agent"], "unknown agent(s) ['no-such-agent']; agents: ["),
    (["--mode", "sideways"], "valid modes"),
    (["--suite", "no-such-suite"], "unknown suite 'no-such-suite'; valid suites: ['default'"),
    (["--backend", "threads"], "valid backends"),
    (["--resume"], "--out"),
    (["--retry-failed", "--out", "x"], "--resume"),
    (["--episodes", "x"], "argument --episodes: invalid int value: 'x' (python -m pad_sim.bench "
                          "--help lists the options)"),
    (["--ou", "x"], "unrecognized arguments: --ou x"),  # no abbreviations
])
def test_bad_arguments_fail_at_once_with_choices(args, needle):
    p = run_cli(*args)
    assert needle in one_line_error(p)
    if needle.startswith("unknown agent"):
        assert "'constant-velocity'" in p.stderr and "'expert'" in p.stderr
        assert "planner specs: ['dense-driving'" in p.stderr and "'sa-nmp-driving'" in p.stderr


def _file(tmp: Path) -> list[str]:
    (tmp / "taken").write_text("a file\n")
    return ["--out", str(tmp / "taken")]


def _records(tmp: Path) -> list[str]:
    (tmp / "old").mkdir()
    (tmp / "old" / "records.jsonl").write_text('{"key": "k"}\n')
    return ["--out", str(tmp / "old")]


def _empty(tmp: Path) -> list[str]:
    (tmp / "empty").mkdir()
    return ["--resume", "--out", str(tmp / "empty")]


def _bad_env(tmp: Path) -> list[str]:
    (tmp / "bad_env.toml").write_text('name = "bad"\n[[scenarios]]\nfamily = "highway"\n'
                                      'env = { duration_s = 4.0, lanes_cuont = 3 }\n')
    return ["--suite", str(tmp / "bad_env.toml"), "--out", str(tmp / "run")]


def _bad_nested_env(tmp: Path) -> list[str]:
    (tmp / "bad_lidar.toml").write_text('name = "bad"\n[[scenarios]]\nfamily = "merge"\n'
                                        'name = "m"\nenv = { lidar = { beams = 3 } }\n')
    return ["--suite", str(tmp / "bad_lidar.toml"), "--out", str(tmp / "run")]


@pytest.mark.parametrize("setup,needles", [
    (_file, ["--out {tmp}/taken is a file, not a folder: give a folder path"]),
    (lambda tmp: ["--resume", "--out", str(tmp / "nowhere")],
     ["--resume: there is no run folder {tmp}/nowhere", "drop --resume to start a new run"]),
    (_empty, ["--resume: {tmp}/empty has no records (records.jsonl is missing or empty): "
              "drop --resume"]),
    (_records, ["--out {tmp}/old already has records: add --resume to continue"]),
    (lambda tmp: ["--mode", "open", "--mode", "open", "--out", str(tmp / "run")],
     ["--mode open given twice: give each mode once"]),
    (lambda tmp: ["--mode", "all", "--mode", "open", "--out", str(tmp / "run")],
     ["--mode all already runs every mode: drop the other --mode flags (['open'])"]),
    (_bad_env, ["suite file {tmp}/bad_env.toml: scenarios[0] ('highway') env: unknown config "
                "key(s) ['lanes_cuont']; valid keys are [", "fix the suite file"]),
    (_bad_nested_env, ["suite file {tmp}/bad_lidar.toml: scenarios[0] ('m') env: lidar: "
                       "unknown config key(s) ['beams']"]),
    (lambda tmp: ["--suite", str(tmp / "missing.toml"), "--out", str(tmp / "run")],
     ["suite file not found: {tmp}/missing.toml (give an existing .toml file, or a suite's "
      "name: ['default'"]),
])
def test_bad_input_names_problem_and_fix_and_leaves_nothing(tmp_path, setup, needles):
    args = setup(tmp_path)
    before = tree(tmp_path)
    line = one_line_error(run_cli(*args, "--agent", "constant-velocity", cwd=tmp_path))
    for needle in needles:
        assert needle.format(tmp=tmp_path) in line, line
    assert tree(tmp_path) == before  # no OUT folder, no run.json, nothing touched
    assert not (tmp_path / "results").exists()  # nor the default --out


def test_a_run_the_runner_refuses_leaves_its_folder_as_it_was(tmp_path):
    # records of another code state (here: none recorded): resume is refused by the runner,
    # after the command line was accepted; the run-resume-*.json it wrote is removed again
    run = tmp_path / "run"
    run.mkdir()
    (run / "records.jsonl").write_text(json.dumps(
        {"key": "constant-velocity/open/highway/0", "agent": "constant-velocity"}) + "\n")
    before = tree(tmp_path)
    line = one_line_error(run_cli("--agent", "constant-velocity", "--suite", "smoke", "--mode",
                                  "open", "--out", str(run), "--resume", "--no-progress"))
    assert "holds records of another code state than this run" in line
    assert "Pass --allow-mixed" in line
    assert tree(tmp_path) == before


def test_help_lists_the_suites_and_where_their_files_are():
    p = run_cli("--help")
    assert p.returncode == 0
    folder = data_dir("benchmarks")  # benchmarks/ here; the package data after pip install .
    assert f"suites (--suite NAME: the file NAME.toml in {folder}; or --suite PATH.toml" in p.stdout
    for name in suite_names():
        assert any(line.split()[:1] == [name] for line in p.stdout.splitlines()), name
    assert "  smoke " in p.stdout and "Tests only: highway" in p.stdout
    assert "repeat the flag for several" in p.stdout and "--mode open --mode closed-reactive" in (
        " ".join(p.stdout.split()))


def test_defaults_repeatable_agent_and_mode():
    a = parse_args([])
    assert a.agent == ("sa-nmp",) and a.mode == ("all",) and a.suite == "default"
    assert a.modes == ["open", "closed-nonreactive", "closed-reactive"]
    b = parse_args(["--agent", "expert", "--agent", "constant-velocity", "--mode", "open"])
    assert b.agent == ("expert", "constant-velocity") and b.modes == ["open"]
    c = parse_args(["--mode", "closed-reactive", "--mode", "open"])
    assert c.mode == ("closed-reactive", "open") and c.modes == ["open", "closed-reactive"]
    assert parse_args(["--mode", "all"]).modes == a.modes
    with pytest.raises(ValueError, match="workers"):
        BenchArgs(workers=0)
    with pytest.raises(ValueError, match="given twice"):
        BenchArgs(mode=("open", "closed-reactive", "open"))


def test_resume_command_is_the_run_with_its_out_and_resume():
    out = Path("results/smoke-1")
    assert resume_command(["--agent", "expert", "--suite", "smoke"], out) == (
        "python -m pad_sim.bench --agent expert --suite smoke --out results/smoke-1 --resume")
    assert resume_command(["--out=a b", "--resume", "--mode", "open", "--out", "x"], out) == (
        "python -m pad_sim.bench --mode open --out results/smoke-1 --resume")
    assert resume_command(["--no-resume", "--out", "x y"], Path("x y"), resume=False) == (
        "python -m pad_sim.bench --out 'x y'")


def test_agents_by_name_named_spec_spec_file_and_version(tmp_path):
    spec = tmp_path / "mine.toml"
    spec.write_text('name = "dense-mine"\nnetwork = "dense"\n[map]\nweight = 2.0\n')
    a = parse_args(["--agent", "sa-nmp-driving", "--agent", str(spec), "--agent", "dense@v4"])
    assert a.agent == ("sa-nmp-driving", str(spec), "dense@v4")
    # one record name twice: the spec file names itself what another flag names
    twice = tmp_path / "twice.toml"
    twice.write_text('name = "sa-nmp-driving"\nnetwork = "sa-nmp"\n')
    with pytest.raises(ValueError, match=r"agent given twice: .*\(names \['sa-nmp-driving', "
                                         r"'sa-nmp-driving'\]\)"):
        BenchArgs(agent=("sa-nmp-driving", str(twice)))


def test_bad_agents_say_which_and_why(tmp_path, capsys):
    from pad_sim.agents import UnknownAgentError, resolve_planner

    with pytest.raises(UnknownAgentError):
        resolve_planner("nobody-driving")
    bad_spec = tmp_path / "bad.toml"
    bad_spec.write_text('name = "x"\nnetwork = "expert"\n')
    with pytest.raises(ValueError) as e:
        BenchArgs(agent=("nobody", "expert@v2", str(bad_spec)))
    message = str(e.value)
    # the unknown name alone; the known one and the bad file with the reason
    assert message.startswith("unknown agent(s) ['nobody', \"expert@v2 (agent 'expert' has no "
                              "weights, so no version 2)\", ")
    assert f"{bad_spec}: planner spec 'x': network 'expert' is not a learned agent" in message
    assert "; agents: [" in message and "; planner specs: [" in message
    # a version that does not exist is caught when the agents are built, before any episode
    with pytest.raises(SystemExit) as e:
        check_agents_build(("sa-nmp@v5",))
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{ERROR}agent 'sa-nmp@v5' cannot be built: ValueError: agent 'sa-nmp' "
                          "has no version 5 (v5 was not kept") and err.count("\n") == 1


def test_agent_that_cannot_be_built_fails_clearly(capsys):
    register_agent("broken-test-agent", "pad_sim.no_such_module:make")
    try:
        with pytest.raises(SystemExit) as e:
            check_agents_build(("broken-test-agent",))
        assert e.value.code == 2
        assert capsys.readouterr().err.startswith(
            f"{ERROR}agent 'broken-test-agent' cannot be built: ")
    finally:
        AGENTS.pop("broken-test-agent")
