"""Import-time contracts: kernels enables float64 whichever of kernels and JAX comes first,
and the sweep client (CLI, config, grid, store template, engine) never imports JAX, whose
import (~0.9 s) would otherwise sit in front of every worker's start."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_python(code: str, tmp_path: Path) -> str:
    env = dict(os.environ)
    env.pop("JAX_ENABLE_X64", None)  # as in a fresh shell
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.parametrize("first", ["kernels", "jax"])
def test_kernels_enables_float64_before_or_after_jax(first, tmp_path):
    order = "import kernels\nimport jax\n" if first == "kernels" else "import jax\nimport kernels\n"
    out = run_python(
        order + "import jax.numpy as jnp\n"
        "print(jnp.asarray(1.0).dtype, kernels.bessel_gain(jnp.asarray(0.5)).dtype)\n",
        tmp_path,
    )
    assert out == "float64 float64"


def test_sweep_client_imports_no_jax(tmp_path):
    config = REPO / "configs" / "default.toml"
    out = run_python(
        "import sys\n"
        "import kernels, sweep, sweep.cli, sweep.engine, sweep.tasks\n"
        "from pathlib import Path\n"
        "from sweep.config import load_config\n"
        "from sweep.grid import Grid\n"
        "from sweep.store import create_store\n"
        f"cfg = load_config({str(config)!r})\n"
        "store = Path('t.zarr'); store.mkdir()\n"
        "create_store(store, cfg, Grid.from_config(cfg), 'default.toml')\n"
        "print(kernels.METRIC_NAMES[0], kernels.RIG_FIELDS[0], 'jax' in sys.modules)\n",
        tmp_path,
    )
    assert out == "t_reach a False"
    assert (tmp_path / "t.zarr" / "zarr.json").exists()


def test_every_public_kernels_name_resolves():
    import kernels

    missing = [n for n in kernels.__all__ if not hasattr(kernels, n)]
    assert not missing, missing
    assert "integrate_metrics" in kernels.__all__ and "Status" in kernels.__all__
