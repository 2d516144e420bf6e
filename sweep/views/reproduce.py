"""`sweep reproduce`: rerun the paper's simulated cases figure by figure and write a report.

``reproduce(figs, out_dir)`` runs the cases of Figs. 4, 5, 6, 7, 8, 10, 12 and 13 (the paper-case
configs in ``configs/``, Appendix A's initial states), and returns one ``FigureReport`` per
figure: rows of (the paper's statement, the paper's value, this project's number, whether they
agree), the PNGs it drew and the numbers as a flat dict (``values``) for scripts and tests.
``write_report`` writes ``report.md`` (and ``report.json``) beside the PNGs, with the errata
this project found in the printed equations and the test that proves each (``ERRATA``).

Only simulations are compared: the paper's experimental records (Figs. 7-11 (b), (e),
Fig. 14) are not reproduced and nothing here claims to. Every physics number comes from
``kernels`` (stationary points, eigenfrequencies, linearizations) or from ``sweep.views.simulate``
(the trajectories and their metrics, exactly as a sweep would store them).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

from ..config.errors import ConfigError
from ..store.files import atomic_write
from ..store.provenance import software_version
from .paper import CONFIGS, ERRATA, FIGURES, UNITS_NOTES, Context, FigureReport
from .paper_cases import fig4, fig5, fig6, fig7, fig8, fig10, fig12, fig13

#: each figure's rerun
RUNNERS: dict[int, Callable[[Context], FigureReport]] = {
    4: fig4,
    5: fig5,
    6: fig6,
    7: fig7,
    8: fig8,
    10: fig10,
    12: fig12,
    13: fig13,
}


def reproduce(
    figs: Sequence[int] | None,
    out_dir: str | Path,
    *,
    t_end: float | None = None,
    configs: str | Path | None = None,
) -> list[FigureReport]:
    """reproduce(figs, out_dir, *, t_end=None, configs=None) -> one FigureReport per figure.

    Parameters
    ----------
    figs : sequence of int, optional
        Paper figure numbers (FIGURES); None or empty means all.
    out_dir : str or Path
        Where the PNGs go (created).
    t_end : float, optional
        Cap on every case's horizon, s (shorter runs for tests; rows that need a longer
        horizon say so).
    configs : str or Path, optional
        The folder of the paper-case configs (default the source tree's ``configs/``).

    Returns
    -------
    list of FigureReport

    Raises
    ------
    ConfigError
        An unknown figure number, a bad t_end, a missing config.
    """
    figs = sorted(set(figs or FIGURES))
    bad = [f for f in figs if f not in RUNNERS]
    if bad:
        raise ConfigError(
            f"figure {bad[0]}: not a simulated figure this project reruns; allowed: "
            f"{', '.join(map(str, FIGURES))}"
        )
    if t_end is not None and not (math.isfinite(t_end) and t_end > 0):
        raise ConfigError(f"--t-end {t_end!r}: must be a finite number of seconds > 0")
    ctx = Context(Path(configs) if configs else CONFIGS, Path(out_dir), t_end)
    return [RUNNERS[f](ctx) for f in figs]


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def report_markdown(
    reports: Sequence[FigureReport], *, command: str = "", t_end: float | None = None
) -> str:
    """report_markdown(reports, *, command, t_end) -> the text of report.md."""
    lines = [
        "# Reproduction of the simulated figures",
        "",
        "Pilipchuk, Polczyński, Bednarek & Awrejcewicz, *Guidance of the resonance energy flow "
        "in the mechanism of coupled magnetic pendulums*, Mech. Mach. Theory (2022).",
        "",
        f"Made by `{command or 'sweep reproduce'}` with magpend-sweep {software_version()}. "
        "Each row sets the paper's statement beside the number this project computes; "
        "'agrees' is judged by the criterion stated in the row.",
        "",
        "**Simulations only.** The paper's experimental records (Figs. 7-11 (b), (e), and "
        "Fig. 14) are not reproduced and no experimental data is claimed here. Energies E are "
        "in rad^2/s^2 (the paper's 'J'), currents in A, times in s.",
    ]
    if t_end is not None:
        lines += [
            "",
            f"Horizons capped at {t_end:g} s (`--t-end`): rows that need longer runs say so.",
        ]
    for rep in reports:
        lines += ["", f"## Fig. {rep.number}: {rep.title}", ""]
        lines += [
            "| the paper says | the paper's value | this project | agrees |",
            "|---|---|---|---|",
        ]
        for r in rep.rows:
            verdict = "-" if r.agrees is None else ("yes" if r.agrees else "**no**")
            lines.append(
                f"| {_cell(r.statement)} | {_cell(r.paper)} | {_cell(r.ours)} | {verdict} |"
            )
        for n in rep.notes:
            lines += ["", f"Note: {n}"]
        for png in rep.pngs:
            lines += ["", f"![Fig. {rep.number}]({png})"]
    lines += [
        "",
        "## Errata found in the printed equations",
        "",
        "Each correction is derived in docs/averaging.md and proven by the test named.",
        "",
        "| where | printed | derived | test |",
        "|---|---|---|---|",
    ]
    for e in ERRATA:
        lines.append(f"| {_cell(e.where)} | {_cell(e.printed)} | {_cell(e.derived)} | `{e.test}` |")
    lines += ["", "Units stated differently from the paper (no equation changes):", ""]
    lines += [f"- {n}" for n in UNITS_NOTES]
    return "\n".join(lines) + "\n"


def _jsonable(v):
    if isinstance(v, (bool, int, str)):
        return v
    v = float(v)
    return v if math.isfinite(v) else None


def write_report(
    reports: Sequence[FigureReport],
    out_dir: str | Path,
    *,
    command: str = "",
    t_end: float | None = None,
) -> Path:
    """write_report(reports, out_dir, *, command, t_end) -> the path of report.md (and
    report.json beside it: every figure's values and rows)."""
    out = Path(out_dir)
    text = report_markdown(reports, command=command, t_end=t_end)
    atomic_write(out / "report.md", lambda tmp: tmp.write_text(text))
    blob = {
        "software_version": software_version(),
        "t_end_cap": t_end,
        "figures": {
            str(r.number): {
                "title": r.title,
                "values": {k: _jsonable(v) for k, v in r.values.items()},
                "rows": [vars(x) for x in r.rows],
                "pngs": r.pngs,
            }
            for r in reports
        },
        "errata": [vars(e) for e in ERRATA],
    }
    atomic_write(out / "report.json", lambda tmp: tmp.write_text(json.dumps(blob, indent=1)))
    return out / "report.md"
