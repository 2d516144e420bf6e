"""``sweep.simulate``: one trajectory of a config, at its [simulate] state or at a point of
its grid, with its metrics also as attributes."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from .configs import resolve

if TYPE_CHECKING:
    import xarray as xr


def simulate(
    config: Any,
    point: Mapping[str, float] | None = None,
    *,
    set: Mapping[str, Any] | None = None,  # the CLI's --set
    **overrides: Any,
) -> xr.Dataset:
    """simulate(config, point=None, *, set, **overrides) -> the Dataset of `sweep simulate`.

    ``point``: a value for each swept dimension of the config's grid (E0, P0, Delta0, the
    law's gains, ...), as `sweep simulate --point`; a dimension of one value may be left
    out. None: the config's [simulate] state and its [control] gains. Every metric is a 0-d
    variable and an attribute of the same name (NaN where its declared fill value).

    Raises
    ------
    ConfigError
        A bad config, override or point, or a case `sweep simulate` refuses.
    """
    import kernels

    from ..views.point import parse_point, point_config
    from ..views.simulate import check_simulate
    from ..views.simulate import simulate as trajectory

    cfg, data, name = resolve(config, set, overrides)
    if point is not None:
        text = ",".join(f"{k}={float(v)!r}" for k, v in point.items())
        cfg = point_config(data, parse_point(text, cfg))
    check_simulate(cfg)
    kernels.configure_jax()
    ds = trajectory(cfg, name=name, invocation=f"sweep.simulate({name!r})")
    for k, v in ds.data_vars.items():
        if v.ndim == 0:
            ds.attrs[k] = v.values.item()
    return ds
