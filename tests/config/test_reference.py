"""Issue 8, items 2 and 3: the config reference ships (docs/CONFIG.md, generated and current),
`sweep config CONFIG` prints the effective config, errors point to the reference and suggest
the key a typo meant, and numbers are typed strictly.

The table of refusals runs the CLI's entry point (``sweep.cli.main``, the code the console
script runs) in process, each case in its own folder; the reference, the effective config and
one refusal run the real console script.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

import kernels as K
from sweep import cli
from sweep.config import Config, Spread, load_config
from sweep.config.reference import section_model
from tests._cli import CONFIGS, REPO
from tests._cli import sweep as run_sweep

REFERENCE = REPO / "docs" / "CONFIG.md"

#: (id, config text, --set items, substrings of the one-line error)
REFUSED = [
    ("typo-control-io", "[control]\nio = 0.2\n", (), ["control.io", "did you mean control.i0?"]),
    ("typo-section", '[modle]\nkind = "full"\n', (), ["modle", "did you mean model?"]),
    ("typo-rig", "[model.params]\nkee = 1e-3\n", (), ["model.params.kee", "model.params.ke?"]),
    ("typo-grid-dim", "[grid]\nE = [5.0]\n", (), ["grid.E ", "did you mean grid.E0?"]),
    ("typo-law", '[control]\nlaw = "feedbak"\n', (), ["control.law", "'feedback'?"]),
    ("typo-choice", '[model]\nkind = "ful"\n', (), ["model.kind", "'full'?"]),
    ("bool-gain", "[control]\ni0 = true\n", (), ["control.i0 = true", "expected a number"]),
    ("string-gain", '[control]\ni0 = "0.2"\n', (), ['control.i0 = "0.2"', "without quotes"]),
    ("bool-float", "[integrator]\nt_end = true\n", (), ["integrator.t_end = true"]),
    ("string-float", '[simulate]\nE0 = "30"\n', (), ['simulate.E0 = "30"', "without quotes"]),
    ("bool-target", "[control]\ntarget = true\n", (), ["control.target = true", "1 or 2"]),
    ("float-target", "[control]\ntarget = 2.0\n", (), ["control.target = 2.0"]),
    ("int-bool", "[integrator]\nearly_exit = 1\n", (), ["integrator.early_exit = 1", "true or"]),
    ("float-int", "[run]\nchunk_points = 4096.0\n", (), ["run.chunk_points = 4096.0", "integer"]),
    ("set-bool-gain", "", ("control.i0=true",), ["control.i0 = true"]),
    ("grid-bool", "[grid]\nE0 = [5.0, true]\n", (), ["grid.E0[1] = true"]),
    ("grid-string", '[grid]\nE0 = "5"\n', (), ['grid.E0 = "5"', "a range {start, stop, num}"]),
    ("grid-extra-string", '[grid]\nke = [1e-3, "x"]\n', (), ['grid.ke[1] = "x"']),
    (
        "range-step",
        "[grid]\nE0 = {start = 5.0, stop = 40.0, step = 5.0}\n",
        (),
        ["grid.E0", "unknown key step", "start, stop, num", "spacing", "endpoint", "num = 8"],
    ),
    ("range-num-float", "[grid]\nE0 = {start = 5.0, stop = 40.0, num = 8.0}\n", (), ["num"]),
    (
        "unsorted-list",
        "[grid]\ni0 = [0.35, 0.0, 0.1]\n",
        (),
        ["grid.i0 = [0.35, 0.0, 0.1]", "not in order", "[0.0, 0.1, 0.35]"],
    ),
    (
        "range-as-list",
        "[grid]\nE0 = [5.0, 40.0, 36]\n",
        (),
        ["grid.E0 = [5.0, 40.0, 36]", "{start = 5.0, stop = 40.0, num = 36}"],
    ),
    ("rig-grid-range", "[grid]\na = [0.0, 1e-3]\n", (), ["grid.a = 0", "a > 0"]),
]

#: configs that are valid: integers where floats go, an ordered decreasing list, a sorted list
ACCEPTED = [
    ("int-for-float", "[integrator]\nt_end = 20\n[grid]\nE0 = [5, 10]\n"),
    ("decreasing-list", "[grid]\nP0 = [0.5, 0.0, -0.5]\n"),
    ("sorted-three", "[grid]\nE0 = [5.0, 10.0, 36.0]\n"),
]


def _config(folder: Path, text: str, *sets: str, capsys) -> tuple[int, str, str]:
    """`sweep config case.toml [--set ...]` in ``folder`` through the CLI's entry point."""
    (folder / "case.toml").write_text(text)
    args = [a for s in sets for a in ("--set", s)]
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        rc = cli.main(["config", "case.toml", *args])
    finally:
        os.chdir(cwd)
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize(("case", "text", "sets", "parts"), REFUSED, ids=[c[0] for c in REFUSED])
def test_bad_value_exits_2_naming_it_and_the_reference(tmp_path, capsys, case, text, sets, parts):
    rc, out, err = _config(tmp_path, text, *sets, capsys=capsys)
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for part in parts:
        assert part in lines[0], lines[0]
    assert "docs/CONFIG.md" in lines[0]
    assert out == ""


def test_the_console_script_refuses_a_typo_with_the_closest_key(tmp_path):
    (tmp_path / "case.toml").write_text("[control]\nio = 0.2\n")
    proc = run_sweep("config", "case.toml", cwd=tmp_path)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == (
        "sweep config: error: unknown key control.io (value 0.2); did you mean control.i0? "
        "(allowed: law, target, A, B, tk, i0, eta, coils); see docs/CONFIG.md"
    )


@pytest.mark.parametrize(("case", "text"), ACCEPTED, ids=[c[0] for c in ACCEPTED])
def test_valid_numbers_are_accepted(tmp_path, capsys, case, text):
    rc, out, err = _config(tmp_path, text, capsys=capsys)
    assert rc == 0, err
    effective = tomllib.loads(out)
    given = tomllib.loads(text)
    for section, keys in given.items():
        for k, v in keys.items():
            assert effective[section][k] == v  # as written (integers read as floats)


def test_the_committed_reference_is_current(tmp_path):
    """docs/CONFIG.md is exactly what `sweep config --reference` prints (run `make docs`)."""
    proc = run_sweep("config", "--reference", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == REFERENCE.read_text(), "docs/CONFIG.md is out of date: run make docs"


def test_the_reference_has_every_key_and_the_laws_as_formulas():
    text = REFERENCE.read_text()
    rows = {line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| `")}

    def walk(model):
        for name, field in model.model_fields.items():
            sub = section_model(field.annotation)  # a sub-table, also an optional one
            if sub is not None:
                yield f"[{name}]"
                yield from walk(sub)
            else:
                yield f"`{name}`"

    for item in walk(Config):
        if item.startswith("["):
            continue
        assert item in rows, f"{item} is not in docs/CONFIG.md"
    for name in (*K.gain_specs(), *K.option_specs(), "E0", "P0", "Delta0", "start", "num"):
        assert f"`{name}`" in rows
    for section in ("[model]", "[model.params]", "[control]", "[integrator]", "[grid]", "[run]",
                    "[uncertainty]", "[uncertainty.params]", "[realism]"):  # fmt: skip
        assert f"## {section}" in text or f"### {section}" in text
    for name in Spread.model_fields:  # the keys of a spread table
        assert f"`{name}`" in rows
    # the robustness keys and dimensions with their units and ranges
    assert "| `update_period` | float (optional) | unset | s | update_period > 0 |" in text
    assert "| `samples` | integer | `64` |  | 1 <= samples <= 65536 |" in text
    assert "| `ke_rel` |  | ke_rel >= 0 (uniform: < 1; normal: <= 1) |" in text
    for law in K.LAWS.values():
        assert f"### `{law.name}`" in text and f"$$\n{law.formula}\n$$" in text
    # the formulas of (19), (22), (24) as the kernels compute them
    assert r"A + B \sin^2" in text and r"-i_0\, Q" in text and r"1 - e^{-\eta E}" in text
    assert "| `i0` | float | `0.35` | A | i0 >= 0 | `feedback`, `feedback_decay` |" in text
    assert "| `dt` | float | `0.001` | s | 0 < dt <= 0.1 |" in text


def test_sweep_config_prints_the_effective_config(tmp_path):
    """Defaults filled in and marked, --set applied, units as comments; it loads back as the
    same config (same fingerprint)."""
    src = CONFIGS / "fig13_rotating.toml"
    proc = run_sweep("config", src, "--set", "control.i0=0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "effective.toml"
    out.write_text(proc.stdout)
    cfg = load_config(src, ["control.i0=0.5"])
    back = load_config(out)
    assert back == cfg and back.fingerprint() == cfg.fingerprint()
    assert f"config_sha256 = {cfg.fingerprint()}" in proc.stdout
    lines = {ln.split(" = ")[0]: ln for ln in proc.stdout.splitlines() if " = " in ln}
    assert lines["i0"].split("#")[1].strip() == "A"  # given by --set: units, no default mark
    assert lines["phi_max"].split("#")[1].strip() == "rad, default"  # not in the file
    assert lines["e_floor"].endswith("# default")
    assert lines["dt"].split("#")[1].strip() == "s"  # in the file
    data = tomllib.loads(proc.stdout)
    assert data["integrator"]["averaged_dt"] == 0.1 and data["simulate"]["save_dt"] == 0.01
