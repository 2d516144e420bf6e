"""Import-time contracts: importing kernels changes no process state (no environment
variable, no JAX setting) and imports no JAX; ``kernels.configure_jax()`` is the one function
that sets float64 and the CPU's XLA flags, whichever of kernels and JAX comes first; asking
for float64 without it is an error that names the fix; and the sweep client (CLI, config,
grid, store template, engine) never imports JAX, whose import (~0.9 s) would otherwise sit in
front of every worker's start."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import kernels as K

REPO = Path(__file__).resolve().parents[1]


def run_python(code: str, tmp_path: Path, **env_extra: str) -> str:
    env = dict(os.environ)
    for key in ("JAX_ENABLE_X64", "XLA_FLAGS"):  # as in a fresh shell
        env.pop(key, None)
    env.update(env_extra)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    r = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
        timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_importing_kernels_changes_no_process_state(tmp_path):
    out = run_python(
        "import os, sys\n"
        "before = dict(os.environ)\n"
        "import kernels\n"
        "names = (list(kernels.LAWS), list(kernels.METRICS), kernels.Status.OK)\n"
        "print(dict(os.environ) == before, 'jax' in sys.modules)\n"
        "kernels.bessel_gain\n"  # a JAX-backed name: loads JAX, still sets nothing
        "import jax\n"
        "print(dict(os.environ) == before, jax.config.jax_enable_x64)\n",
        tmp_path,
    )
    assert out.splitlines() == ["True False", "True False"]


@pytest.mark.parametrize("first", ["configure", "jax"])
def test_configure_jax_enables_float64_before_or_after_jax(first, tmp_path):
    order = (
        "kernels.configure_jax()\nimport jax\n"
        if first == "configure"
        else "import jax\nkernels.configure_jax()\n"
    )
    out = run_python(
        "import kernels\n" + order + "import jax.numpy as jnp\n"
        "print(jnp.asarray(1.0).dtype, kernels.bessel_gain(jnp.asarray(0.5)).dtype)\n",
        tmp_path,
    )
    assert out == "float64 float64"


def test_float64_without_configure_is_an_error_naming_the_fix(tmp_path):
    out = run_python(
        "import numpy as np, kernels as K\n"
        "p = K.model_params(K.PRESETS['small'])\n"
        "y0 = np.asarray(K.state_from_epd(30.0, 0.02, 3.0, 0.0, float(p.Omega)), np.float64)\n"
        "try:\n"
        "    spec = K.Spec(K.FULL, K.Controller('feedback'), dt=1e-3, t_end=0.01)\n"
        "    K.integrate_metrics(spec, y0[:, None], K.Inputs(p))\n"
        "except K.PrecisionError as err:\n"
        "    print(err)\n",
        tmp_path,
    )
    assert "kernels.configure_jax()" in out and "float64" in out


def test_xla_flags_follow_the_cpu_and_the_users_flags_win(tmp_path, monkeypatch):
    assert K.xla_cpu_flags({"avx2", "fma"}) == ()  # AVX2-only: XLA's own default
    assert K.xla_cpu_flags({"avx2", "avx512f"}) == ("--xla_cpu_prefer_vector_width=512",)
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu sse2 AVX2 fma\nbugs\t: x\n")
    assert K.cpu_features(str(cpuinfo)) == {"fpu", "sse2", "avx2", "fma"}
    assert K.cpu_features(str(tmp_path / "missing")) == frozenset()  # other systems
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_prefer_vector_width=256 --xla_foo=1")
    K.configure_jax(features={"avx512f"})
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_prefer_vector_width=256 --xla_foo=1"
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1")
    K.configure_jax(features={"avx512f"})
    assert os.environ["XLA_FLAGS"] == "--xla_foo=1 --xla_cpu_prefer_vector_width=512"
    K.configure_jax(features={"avx512f"})  # twice: nothing added twice
    assert os.environ["XLA_FLAGS"] == "--xla_foo=1 --xla_cpu_prefer_vector_width=512"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX2")  # AVX-512 emulated away
    K.configure_jax(features={"avx512f"})
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_max_isa=AVX2"
    monkeypatch.delenv("XLA_FLAGS")
    K.configure_jax(features={"avx2"})
    assert "XLA_FLAGS" not in os.environ


def test_sweep_client_imports_no_jax(tmp_path):
    config = REPO / "configs" / "default.toml"
    out = run_python(
        "import sys\n"
        "import kernels, sweep, sweep.cli, sweep.engine.execute, sweep.engine.tasks\n"
        "from pathlib import Path\n"
        "from sweep.cli import build_parser\n"
        "from sweep.config import load_config\n"
        "from sweep.store import Grid\n"
        "from sweep.engine.records import Records, pack\n"
        "from sweep.store import create_store\n"
        f"cfg = load_config({str(config)!r})\n"
        "build_parser()\n"
        "pack(Records.from_config(cfg))\n"
        "store = Path('t.zarr'); store.mkdir()\n"
        "create_store(store, cfg, Grid.from_config(cfg), 'default.toml')\n"
        "print(list(kernels.METRICS)[0], kernels.RIG_FIELDS[0], 'jax' in sys.modules)\n",
        tmp_path,
    )
    assert out == "t_reach a False"
    assert (tmp_path / "t.zarr" / "zarr.json").exists()


def test_import_sweep_stays_light_and_the_api_loads_on_first_use(tmp_path):
    """``import sweep`` imports neither JAX, distributed, xarray's accessor module nor the API
    (issue 24); ``sweep.run`` loads the API, still without JAX or distributed."""
    out = run_python(
        "import sys\n"
        "import sweep\n"
        "heavy = ('jax', 'distributed', 'sweep.api')\n"
        "print([m for m in heavy if m in sys.modules], 'run' in sweep.__all__)\n"
        "sweep.run, sweep.open, sweep.simulate\n"
        "print([m for m in heavy if m in sys.modules])\n",
        tmp_path,
    )
    assert out.splitlines() == ["[] True", "['sweep.api']"]


def test_every_public_kernels_name_resolves():
    import kernels

    missing = [n for n in kernels.__all__ if not hasattr(kernels, n)]
    assert not missing, missing
    assert "integrate_metrics" in kernels.__all__ and "Status" in kernels.__all__
    assert dir(kernels) == sorted(kernels.__all__)


def _defined_names(path: Path) -> set[str]:
    """The names a module's source binds at its top level itself (not by an import)."""
    import ast

    names = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:  # a name, or a tuple of names (A, B = 0, 1)
                names |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
    return names


def test_public_names_are_the_submodules_all_and_each_module_defines_its_own():
    """kernels' names come from the submodules' __all__ (read from their sources without
    importing them, so the list cannot drift from the modules); every submodule declares
    __all__, and each name in it is one the module defines (not one it imports)."""
    import importlib

    import kernels

    paths = sorted(p for p in Path(kernels.__file__).parent.glob("_*.py") if p.stem != "__init__")
    union: list[str] = []
    for path in paths:
        module = importlib.import_module(f"kernels.{path.stem}")
        assert isinstance(getattr(module, "__all__", None), list), f"{path.stem}: no __all__"
        assert list(kernels._declared(path)) == module.__all__, path.stem
        foreign = set(module.__all__) - _defined_names(path)
        assert not foreign, f"{path.stem} exports names it does not define: {sorted(foreign)}"
        for name in module.__all__:
            assert getattr(kernels, name) is getattr(module, name), name
        union += module.__all__
    assert sorted(union) == sorted(kernels.__all__) and len(set(union)) == len(union)
    eager = {n for m in kernels._EAGER for n in importlib.import_module(f"kernels.{m}").__all__}
    assert set(kernels._LAZY) == set(union) - eager
