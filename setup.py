"""Build hook (all other metadata is in pyproject.toml): ship the data folders in the wheel.

The scenario presets ``envs/*.toml``, the suites ``benchmarks/*.toml`` and the agent cards and
weights ``agents/**`` stay at the top of the checkout; a (non-editable) build copies them into
the package as ``pad_sim/_data/<folder>/...``, where :func:`pad_sim.config.data_dir` finds them
when no checkout is around. Editable installs read the checkout's folders directly.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
DATA = {"envs": ("*.toml",), "benchmarks": ("*.toml",),
        "agents": ("*.toml", "*/v*.pt")}
"""Data folder -> the files of it that the package ships (glob patterns)."""


def data_files() -> list[Path]:
    """Every shipped data file, relative to the checkout."""
    return sorted(p.relative_to(ROOT) for folder, patterns in DATA.items()
                  for pattern in patterns for p in (ROOT / folder).glob(pattern) if p.is_file())


class BuildPyWithData(build_py):
    """``build_py`` that also copies :data:`DATA` to ``<build_lib>/pad_sim/_data``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for rel in data_files():
            dst = Path(self.build_lib, "pad_sim", "_data", rel)
            self.mkpath(str(dst.parent))
            self.copy_file(str(ROOT / rel), str(dst))

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        extra = [] if getattr(self, "editable_mode", False) else [
            str(Path(self.build_lib, "pad_sim", "_data", rel)) for rel in data_files()]
        return [*super().get_outputs(include_bytecode), *extra]


setup(cmdclass={"build_py": BuildPyWithData})
