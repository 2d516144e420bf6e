"""The install is split (issue 24): `make run` installs only what running needs, `make test`
adds the test extra and the benchmark extra (the suite checks the peers' results), `make bench`
the benchmark extra (read from `make -n`: nothing is
installed here); CI runs `make test`."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _plan(target: str, tmp_path: Path) -> str:
    if shutil.which("make") is None:
        pytest.skip("no make on this machine")
    r = subprocess.run(
        ["make", "-n", "-C", str(REPO), f"VENV={tmp_path / 'venv'}", target],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_make_run_installs_only_the_runtime_and_test_and_bench_add_their_extras(tmp_path):
    run, test, bench = (_plan(t, tmp_path) for t in ("run", "test", "bench"))
    assert "pip install --quiet -e ." in run
    assert "[test]" not in run and "[bench]" not in run
    assert "-e '.[test,bench]'" in test and "pytest" in test
    assert "-e '.[bench]'" in bench and "[test]" not in bench
    assert "make test" in (REPO / ".ci" / "run").read_text()


def test_the_runtime_dependencies_hold_no_test_or_bench_tool():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    runtime = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    for tool in (*extras["test"], *extras["bench"]):
        name = tool.split(">")[0].split("=")[0].split("[")[0]
        assert name not in runtime, name
    assert {"nbclient>=0.10", "jupytext>=1.16"} <= set(extras["test"])
