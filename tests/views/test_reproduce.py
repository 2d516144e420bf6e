"""`sweep reproduce` on reduced durations (every case capped at 13 s): Figs. 4, 5 and 13, the
numbers it reports checked against independent computations (closed forms from Table 2,
`sweep simulate` of the same configs, the measured times of tests/views/test_paper_cases.py),
the report's text, its PNGs, and the errata's tests."""

from __future__ import annotations

import ast
import json
import math

import matplotlib.image
import numpy as np
import pytest

import kernels as K
from sweep.cli import build_parser
from sweep.config import ConfigError, load_config
from sweep.views.paper import ERRATA, FIGURES
from sweep.views.reproduce import reproduce, write_report
from sweep.views.simulate import simulate, simulate_metrics
from tests._cli import CONFIGS, REPO, tree
from tests._cli import sweep as run_sweep
from tests.views.test_paper_cases import FIG13, TIME

CAP = 13.0  # s: past every localization of Figs. 5 and 13


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    reps = {r.number: r for r in reproduce([13, 4, 5], out, t_end=CAP)}
    write_report(list(reps.values()), out, command="sweep reproduce 4 5 13 --t-end 13", t_end=CAP)
    return reps, out


def test_figure_order_and_files(reports):
    reps, out = reports
    assert list(reps) == [4, 5, 13]  # sorted, whatever order was asked
    for n, rep in reps.items():
        assert rep.pngs == [f"fig{n:02d}.png"]
        img = matplotlib.image.imread(out / rep.pngs[0])
        assert img.shape[0] > 500 and img[..., :3].std() > 0.05
    assert sorted(p.name for p in out.iterdir()) == [
        "fig04.png", "fig05.png", "fig13.png", "report.json", "report.md",
    ]  # fmt: skip


def test_fig4_numbers(reports):
    """The critical currents from Table 2's large magnets in closed form, (5) equal to the
    Hessian of (4) everywhere, and the paper's three statements."""
    rep = reports[0][4]
    r = K.PRESETS["large"]
    W2, k = r.mgs / r.J, r.a / (r.b * r.J)
    beta = r.ke / r.mgs
    v = rep.values
    assert v["diagonal_saddle"] == pytest.approx(W2 / (2 * k), rel=1e-12)
    assert v["diagonal_maximum"] == pytest.approx((1 + 2 * beta) * W2 / (2 * k), rel=1e-12)
    assert v["one_coil"] == pytest.approx((1 + 2 * beta) * W2 / (2 * k * (1 + beta)), rel=1e-12)
    assert v["asymptote"] == pytest.approx((1 + beta) * W2 / (2 * k), rel=1e-12)
    assert v["hessian_agreement"] == 1.0 and v["hessian_max_rel_diff"] < 1e-12
    assert v["negative_all_minimum"]
    assert (v["kind_one_high"], v["kind_other_high"], v["kind_both_high"]) == (1, 1, 2)
    assert [row.agrees for row in rep.rows] == [True, True, True, None]


def test_fig5_numbers(reports):
    """As `sweep simulate` gives them for the same configs capped at 13 s, and as
    tests/views/test_paper_cases.py measured them (11.913 s, 12.46 s, 22.7 %)."""
    rep = reports[0][5]
    v = rep.values
    over = [f"integrator.t_end={CAP}"]
    full = simulate(load_config(CONFIGS / "fig05_open_loop.toml", over))
    assert v["t_reach"] == float(full.t_reach)
    assert v["t_reach"] == pytest.approx(11.913, rel=TIME) and v["E_reach"] == pytest.approx(
        0.2266, rel=0.01
    )
    assert v["t_p99"] == pytest.approx(12.46, rel=TIME)
    assert v["q_max_before_reach"] == float(full.Q.values[full.t.values <= v["t_reach"]].max()) < 0
    assert abs(v["t_reach_averaged"] - v["t_reach"]) < 0.5 and v["max_dP_averaged"] < 0.1
    free = simulate_metrics(load_config(CONFIGS / "fig05_free.toml", over))
    assert math.isnan(v["free_t_reach"]) and math.isnan(float(free["t_reach"]))
    assert v["free_P_min"] == pytest.approx(-0.0613, rel=0.02)  # test_paper_cases' minimum
    assert [row.agrees for row in rep.rows] == [True, True, True, True]


def test_fig13_numbers(reports):
    """Every start localizes at the times tests/views/test_paper_cases.py measured, from the mode
    it starts in; i0 = 0.5 A fluctuates less; from P(0) = -0.95 the rotating start gives the
    energy back to equipartition for a while (the report's one 'no', a finding)."""
    rep = reports[0][13]
    v = rep.values
    modes = {
        "antiphase": "antiphase",
        "rotating": "elliptic",
        "rotating_i0_0.5": "elliptic",
        "inphase": "inphase",
    }
    for key, mode in modes.items():
        t_reach, E_reach = FIG13[f"fig13_{key}"]
        assert v[f"{key}_t_reach"] == pytest.approx(t_reach, rel=TIME)
        assert v[f"{key}_E_reach"] == pytest.approx(E_reach, rel=0.01)
        assert v[f"{key}_success"] and v[f"{key}_start_mode"] == mode
        assert v[f"{key}_transfer_mode"] == mode
        assert abs(v[f"{key}_t_reach_averaged"] - t_reach) < 0.5
    rot = simulate(load_config(CONFIGS / "fig13_rotating.toml", [f"integrator.t_end={CAP}"]))
    assert v["rotating_P_max"] == float(rot.P.sel(t=slice(6.0, CAP)).max())
    assert v["rotating_P_max"] == pytest.approx(-0.8577, abs=0.005)  # test_paper_cases' value
    assert v["rotating_05_P_max"] < v["rotating_P_max"]
    assert v["stays_rotating_P_max"] > 0.0 > v["stays_antiphase_P_max"]
    assert v["stays_inphase_P_max"] < -0.9
    verdicts = [(row.statement, row.agrees) for row in rep.rows]
    assert [a for _, a in verdicts].count(False) == 1
    failed = next(st for st, a in verdicts if a is False)
    assert failed.startswith("'the energy remains with the second pendulum")


def test_report_text(reports):
    reps, out = reports
    text = (out / "report.md").read_text()
    assert "**Simulations only.**" in text and "no experimental data is claimed" in text
    assert "Horizons capped at 13 s" in text
    for n in (4, 5, 13):
        assert f"## Fig. {n}:" in text and f"![Fig. {n}](fig{n:02d}.png)" in text
    assert "t_reach = 11.913 s" in text and "| about 12 s |" in text
    assert "0.1120 A" in text
    assert text.count("| **no** |") == 1
    for e in ERRATA:
        assert e.test in text
    blob = json.loads((out / "report.json").read_text())
    assert blob["figures"]["5"]["values"]["t_reach"] == reps[5].values["t_reach"]
    assert blob["figures"]["5"]["values"]["free_t_reach"] is None  # NaN as null
    assert blob["t_end_cap"] == CAP


def test_every_erratum_names_a_test_that_exists():
    for e in ERRATA:
        path, _, name = e.test.partition("::")
        tree_ = ast.parse((REPO / path).read_text())
        names = {n.name for n in ast.walk(tree_) if isinstance(n, ast.FunctionDef)}
        assert name in names, e.test


def test_cli_reproduce_fig4_and_refusals(tmp_path):
    proc = run_sweep("reproduce", "4", "-o", tmp_path / "rep", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Fig.  4: 4 rows, agrees: yes yes yes -" in proc.stdout
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == [
        "fig04.png",
        "report.json",
        "report.md",
    ]
    assert "sweep reproduce 4 -o" in (tmp_path / "rep" / "report.md").read_text()
    before = tree(tmp_path)
    proc = run_sweep("reproduce", "9", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "figure 9" in lines[0] and "allowed: " + ", ".join(map(str, FIGURES)) in lines[0]
    for args, named in ((("4", "--t-end", "-1"), "--t-end"), (("4", "--set", "a.b=1"), "--set")):
        parsed = build_parser().parse_args(["reproduce", *args, "-o", str(tmp_path / "other")])
        with pytest.raises(ConfigError, match=f"^{named}"):
            parsed.handler(parsed)
    assert tree(tmp_path) == before
    with pytest.raises(ConfigError, match=r"cannot read fig05_open_loop\.toml"):
        reproduce([4], tmp_path / "x", configs=tmp_path)
    assert not np.any([p.name == "x" for p in tmp_path.iterdir()])
