"""`sweep certify STORE`: is the map converged in the step size and in the friction smoothing?

Every done point (or a seeded random fraction of them) is computed again twice, with the
model's step halved (``integrator.dt`` for the full model, ``integrator.averaged_dt`` for the
averaged one; a multi-fidelity store's points with the model and step that decided them:
the coarse screen's at screen_dt / 2, the full model's at integrator.dt / 2) and with
``model.friction_eps`` halved, on Dask workers in dense batches. A point is *certified* when
its ``success`` is the same in both; the store gains two annotation variables:

- ``certified`` (uint8; 1 unchanged, 0 flipped; missing (255) where not checked);
- ``t_reach_shift`` (s): the largest |change of t_reach| over the two recomputations (NaN where
  not checked, or where t_reach is missing in the original or in a recomputation).

The summary gives the agreement in basin-boundary cells (a grid neighbour along E0, P0 or
Delta0 has the other label) and in interior cells apart, per check, and lists the cells that
flip.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import MULTIFIDELITY, Config, ConfigError, study_dims
from .basins import percent, share

#: the checks: name -> (what is halved, how the config key is found)
CHECKS = ("dt/2", "friction_eps/2")
CERTIFIED_ATTRS = {
    "units": "1",
    "long_name": "success unchanged with the step halved and with friction_eps halved "
    "(missing: not checked)",
    "flag_values": [0, 1],
    "flag_meanings": "flipped unchanged",
}
SHIFT_ATTRS = {
    "units": "s",
    "long_name": "largest change of t_reach with the step halved or friction_eps halved",
}


@dataclass
class CertifyReport:
    """What `sweep certify` found.

    Parameters
    ----------
    checked : int
        Points recomputed.
    flipped : dict of str to numpy.ndarray
        Per check, bool over the checked points: success changed.
    index : numpy.ndarray
        Flat grid indices of the checked points.
    boundary : numpy.ndarray
        Bool over the checked points: a basin-boundary cell.
    shift : numpy.ndarray
        t_reach shift (s) over the checked points.
    """

    store: Path
    checked: int
    index: np.ndarray
    flipped: dict[str, np.ndarray]
    boundary: np.ndarray
    shift: np.ndarray
    original: np.ndarray
    steps: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0
    #: uint8 over the checked points: the certified value an interrupted run left (255 where
    #: this run computed the point; which check flipped a resumed point is not recorded)
    prior: np.ndarray | None = None

    @property
    def certified(self) -> np.ndarray:
        """Bool over the checked points: unchanged by every check."""
        out = np.ones(self.checked, bool)
        for f in self.flipped.values():
            out &= ~f
        if self.prior is not None:
            out = np.where(self.prior != 255, self.prior == 1, out)
        return out

    @property
    def resumed(self) -> int:
        """Checked points an interrupted run had certified (not computed again)."""
        return 0 if self.prior is None else int(np.count_nonzero(self.prior != 255))

    def agreement(self, where: str = "all") -> float:
        """Share of certified points among the checked ones ("all"), the interior or the
        boundary cells; NaN where there are none."""
        mask = {"all": None, "interior": ~self.boundary, "boundary": self.boundary}[where]
        return share(self.certified, mask)


def _select(done: np.ndarray, fraction: float | None, seed: int) -> np.ndarray:
    idx = np.flatnonzero(done.reshape(-1))
    if fraction is None or fraction >= 1:
        return idx
    k = max(1, round(fraction * idx.size))
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(idx, size=k, replace=False))


def _draw_index(dims, shape, coords_idx) -> np.ndarray:
    """The draw index of each point (``sweep.engine.lanes.draw_index``: the flat C-order index
    over the grid's dimensions other than the study dimensions), which keys its noise."""
    study = set(study_dims())
    keep = [i for i, d in enumerate(dims) if d not in study]
    if not keep:
        return np.zeros(coords_idx[0].size, np.uint32)
    flat = np.ravel_multi_index([coords_idx[i] for i in keep], tuple(shape[i] for i in keep))
    return flat.astype(np.uint32)


def _variants(base: Config) -> dict[str, Config]:
    """The two recomputation configs of the config that computed a point: its own step
    halved (the [integrator] key of its model's record: integrator.dt at the coarse screen's
    screen_dt gives screen_dt / 2) and friction_eps halved."""
    key = base.model_dt_key
    kind = base.model.kind
    return {
        "dt/2": base.with_model(kind, **{f"integrator.{key}": base.model_dt / 2}),
        "friction_eps/2": base.with_model(
            kind, **{"model.friction_eps": base.model.friction_eps / 2}
        ),
    }


def run_certify(
    store: str | Path,
    *,
    fraction: float | None = None,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    checkpoint_s: float = 60.0,
) -> CertifyReport:
    """run_certify(store, *, fraction=None, seed=0, workers=None, scheduler=None, client=None,
    checkpoint_s=60) -> CertifyReport; writes ``certified`` and ``t_reach_shift`` into the store.

    The points go in rounds (every check of a round's points together), and what is known
    is installed as the annotation unit at least every ``checkpoint_s`` seconds, marked
    ``complete = false``; the same command after a kill keeps those points and computes the
    others (a finished certification is computed again whole).

    Parameters
    ----------
    store : str or Path
        A `sweep run` store (done points only are checked).
    fraction : float, optional
        Check a random fraction (0 < F <= 1) of the done points instead of all.
    seed : int
        Seed of that random choice.
    workers : int, optional
        Local Dask worker processes (default: the store config's run.workers).
    scheduler : str, optional
        Address of a running Dask scheduler.
    client : distributed.Client, optional
        An existing client to use instead of starting one.
    checkpoint_s : float
        Seconds between two installs of the partial annotations (s).

    Raises
    ------
    ConfigError
        Nothing written: not a sweep store, no done point, a bad fraction, a store in use.
    """
    from ..engine.points import evaluate_on_workers, worker_client
    from ..engine.records import Records
    from ..store import Grid, StoreLock
    from .annotations import boundary_of, open_sweep_store, require_nominal, write_annotations

    t0 = time.perf_counter()
    store = Path(store)
    if fraction is not None and not (0 < fraction <= 1):
        raise ConfigError(f"--fraction = {fraction}: allowed 0 < F <= 1")
    info, cfg, g = open_sweep_store(store)
    if info.attrs.get("product") == "compare":
        raise ConfigError(f"store {str(store)!r} is a `sweep compare` store; certify a sweep")
    # [realism] on the nominal rig too: its sensor runs at realism.daq_period whatever the
    # step, and each point's noise is keyed by its grid index, so dt/2 changes the numerics only
    require_nominal(cfg, "sweep certify", store, realism=True)
    dims = info.dims
    coords = {d: np.asarray(g[d][...]) for d in dims}
    grid = Grid(coords, info.chunks)
    with StoreLock(store):
        # chunks that cannot be read (damage: `sweep status --verify` names them) are not done
        (done, success, t_reach), bad = _read(g, grid, ("done", 0), ("success", 0),
                                              ("t_reach", np.nan))  # fmt: skip
        done = done == 1
        for c in bad:
            done[grid.region(c)] = False
        if not done.any():
            raise ConfigError(f"store {str(store)!r} has no computed point yet; run `sweep run`")
        t_reach = t_reach.astype(np.float64)
        idx = _select(done, fraction, seed)
        if cfg.model.kind == MULTIFIDELITY:  # each point with the model and step that decided it
            from .multifidelity import screen_config

            decided = _read(g, grid, ("decided_by", 255))[0][0].reshape(-1)[idx]
            role = "coarse screen" if cfg.coarse_screen else cfg.model.kinds[0]
            bases = {
                "full": (cfg.with_model(cfg.model.kinds[-1]), decided == 1),
                role: (screen_config(cfg), decided != 1),
            }
        else:
            bases = {cfg.model.kind: (cfg, np.ones(idx.size, bool))}
        coords_idx = np.unravel_index(idx, success.shape)
        points = {d: coords[d][c] for d, c in zip(dims, coords_idx, strict=True)}
        draw = _draw_index(dims, success.shape, coords_idx)
        steps = {
            f"{name} {check}": _step_text(check, vcfg)
            for name, (base, sel) in bases.items()
            if sel.any()
            for check, vcfg in _variants(base).items()
        }
        attrs = dict(CERTIFIED_ATTRS)
        attrs["checks"] = "; ".join(f"{k}: {v}" for k, v in steps.items())
        attrs["fraction"] = float(fraction) if fraction is not None else 1.0
        attrs["seed"] = int(seed)
        # an interrupted certification of the same points and checks: its points are kept
        prior_cert, prior_shift = _unfinished(g, grid, attrs, idx)
        resumed = prior_cert != 255
        new_success = {c: np.zeros(idx.size, np.uint8) for c in CHECKS}
        new_t = {c: np.full(idx.size, np.nan) for c in CHECKS}
        computed = np.zeros(idx.size, bool)
        orig = success.reshape(-1)[idx]
        t_orig = t_reach.reshape(-1)[idx]
        records = Records.from_config(cfg)
        batch = int(np.prod(info.chunks))

        def annotations(complete: bool) -> dict:
            """The annotation unit of what is known now (``complete``: every point)."""
            flip = np.zeros(idx.size, bool)
            for c in CHECKS:
                flip |= computed & (new_success[c] != orig)
            with np.errstate(invalid="ignore"):
                shifts = np.stack([np.abs(new_t[c] - t_orig) for c in CHECKS])
            shift = np.where(np.all(np.isfinite(shifts), axis=0), shifts.max(axis=0), np.nan)
            cert = np.full(success.size, 255, np.uint8)
            cert[idx] = np.where(resumed, prior_cert, np.where(computed, ~flip, 255))
            moved = np.full(success.size, np.nan)
            moved[idx] = np.where(resumed, prior_shift, np.where(computed, shift, np.nan))
            return {
                "certified": (cert.reshape(success.shape), {**attrs, "complete": complete}, 255),
                "t_reach_shift": (moved.reshape(success.shape), dict(SHIFT_ATTRS), np.nan),
            }

        with worker_client(workers, scheduler, client, cfg) as client:
            # rounds of a few batches per worker, every check of a round's points together:
            # a checkpoint holds whole points
            todo = np.flatnonzero(~resumed)
            per_round = batch * max(1, len(client.nthreads())) * 2
            last = time.perf_counter()
            for start in range(0, todo.size, per_round):
                in_round = np.zeros(idx.size, bool)
                in_round[todo[start : start + per_round]] = True
                for base, sel in bases.values():
                    part = sel & in_round
                    if not part.any():
                        continue
                    for check, vcfg in _variants(base).items():
                        pts = {d: v[part] for d, v in points.items()}
                        out = evaluate_on_workers(client, vcfg, pts, batch, records, draw[part])
                        new_success[check][part] = out["success"]
                        new_t[check][part] = out["t_reach"]
                computed |= in_round
                more = start + per_round < todo.size
                if more and time.perf_counter() - last >= checkpoint_s:
                    write_annotations(store, grid, annotations(complete=False))
                    last = time.perf_counter()
        final = annotations(complete=True)
        write_annotations(store, grid, final)
        flipped = {c: computed & (new_success[c] != orig) for c in CHECKS}
        shift = final["t_reach_shift"][0].reshape(-1)[idx]
        boundary = boundary_of(success * done, dims, coords).reshape(-1)[idx]
        report = CertifyReport(store, idx.size, idx, flipped, boundary, shift, orig, steps)
        report.prior = np.where(resumed, prior_cert, 255).astype(np.uint8)
    report.wall_s = time.perf_counter() - t0
    return report


def _step_text(check: str, vcfg: Config) -> str:
    if check == "dt/2":
        return f"{vcfg.model_dt_key} = {vcfg.model_dt:g} s"
    return f"friction_eps = {vcfg.model.friction_eps:g} rad/s"


def _unfinished(g, grid, attrs: dict, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The certified values and t_reach shifts (over ``idx``) that an interrupted
    certification with the same checks, fraction and seed left; 255 and NaN elsewhere (and
    everywhere when there is none)."""
    cert = np.full(idx.size, 255, np.uint8)
    shift = np.full(idx.size, np.nan)
    if "certified" not in g or "t_reach_shift" not in g:
        return cert, shift
    had = dict(g["certified"].attrs)
    same = all(had.get(k) == attrs[k] for k in ("checks", "fraction", "seed"))
    if had.get("complete") is not False or not same:
        return cert, shift
    c = _read(g, grid, ("certified", 255))[0][0].reshape(-1)[idx]
    t = _read(g, grid, ("t_reach_shift", np.nan))[0][0].reshape(-1)[idx]
    return c.astype(np.uint8), np.where(c != 255, t, np.nan)


def _read(g, grid, *names: tuple[str, object]) -> tuple[list[np.ndarray], set[int]]:
    """Whole variables of the store ((name, fill) pairs): their values, chunks that cannot
    be read as the fill, and the set of those chunks."""
    from ..store import read_chunks

    out, bad = [], set()
    for name, fill in names:
        values, unreadable = read_chunks(g[name], grid, fill)
        out.append(values)
        bad.update(unreadable)
    return out, bad


def summary(report: CertifyReport, dims, coords, limit: int = 40) -> str:
    """summary(report, dims, coords, limit=40) -> the `sweep certify` report: agreement
    overall, in interior and in boundary cells, per check, the t_reach shifts and the cells
    that flip (at most ``limit`` listed)."""
    from .annotations import point_label

    r = report
    n = r.checked
    lines = [
        f"certify {r.store}: {n:,} points recomputed ("
        + "; ".join(f"{k}: {v}" for k, v in r.steps.items())
        + ")",
        f"success unchanged: {percent(r.agreement())} of the checked points; interior cells "
        f"{percent(r.agreement('interior'))} ({int((~r.boundary).sum()):,} points), boundary "
        f"cells {percent(r.agreement('boundary'))} ({int(r.boundary.sum()):,} points: a "
        "neighbour along E0, P0 or Delta0 has the other label)",
        "flips per check: "
        + ", ".join(f"{c} {int(f.sum())} ({percent(share(f))})" for c, f in r.flipped.items()),
    ]
    if r.resumed:
        lines.append(
            f"resumed: {r.resumed:,} of the points were certified by an interrupted run of "
            f"this command and kept ({n - r.resumed:,} computed now; the flips per check count "
            "these only)"
        )
    ok = np.isfinite(r.shift)
    if ok.any():
        s = r.shift[ok]
        lines.append(
            f"t_reach moved (where reached in every run, {int(ok.sum()):,} points): median "
            f"{np.median(s):.2e} s, 95 % below {np.percentile(s, 95):.2e} s, max {s.max():.2e} s"
        )
    bad = np.flatnonzero(~r.certified)
    if bad.size:
        shape = tuple(len(coords[d]) for d in dims)
        lines.append(f"cells that flip ({bad.size}):")
        for k in bad[:limit]:
            where = point_label(dims, coords, np.unravel_index(r.index[k], shape))
            which = ", ".join(c for c, f in r.flipped.items() if f[k]) or "a check of the run "
            "that was interrupted"
            cell = "boundary" if r.boundary[k] else "interior"
            lines.append(
                f"  {where}: success {int(r.original[k])} -> {1 - int(r.original[k])} "
                f"with {which} ({cell} cell)"
            )
        if bad.size > limit:
            lines.append(f"  ... and {bad.size - limit} more (the store's `certified` == 0)")
    else:
        lines.append("no cell flips")
    return "\n".join(lines) + "\n"
