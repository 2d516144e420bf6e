# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # magpend-sweep from Python
#
# A basin map, a small robustness study and one figure of the paper, each in seconds on two
# cores: the grids here are tiny (refine them for real maps). `sweep.run` computes in memory
# and returns an xarray Dataset; the `ds.magpend` accessor reads it (README, "From Python").

# %%
from IPython.display import Image

import sweep
from sweep.views.reproduce import reproduce

config = {
    "model": {"kind": "full", "magnets": "small"},
    "control": {"law": "feedback_decay"},
    "integrator": {"dt": 1e-3, "t_end": 5.0},
    "grid": {
        "E0": {"start": 8.0, "stop": 32.0, "num": 6},
        "P0": [0.0],
        "Delta0": {"start": 0.0, "stop": 6.283185307179586, "num": 8, "endpoint": False},
        "i0": [0.0, 0.35],
        "eta": [0.2],
    },
}

# %% [markdown]
# ## 1. A basin map
#
# 96 trajectories: the free system (i0 = 0) and the controlled one (i0 = 0.35 A). The
# success rate comes with its 95 % Wilson interval; only computed points count.

# %%
ds = sweep.run(config, progress=False)
rate = ds.magpend.success_rate()
print(
    f"success rate {100 * float(rate.rate):.1f} % "
    f"[{100 * float(rate.lo):.1f}, {100 * float(rate.hi):.1f}] of {int(rate.n)} trajectories"
)

# %% tags=["figure"]
ds.magpend.plot(y="Delta0")  # `sweep plot`'s figure: free beside controlled

# %% [markdown]
# ## 2. Robustness: an uncertain rig
#
# Each point integrated for 8 rigs whose magnetic constant `ke` is drawn with a 20 %
# spread; the store holds `success_prob` with its Wilson interval, drawn as a band.

# %%
robust = {
    **config,
    "grid": {**config["grid"], "E0": [20.0], "i0": [0.0, 0.1, 0.35]},
    "uncertainty": {"samples": 8, "seed": 1, "params": {"ke": {"dist": "normal", "rel": 0.2}}},
}
du = sweep.run(robust, progress=False)
by_gain = du.magpend.success_rate(over=["E0", "P0", "Delta0", "eta"])
for i0, p in zip(by_gain.i0.values, by_gain.rate.values, strict=True):
    print(f"i0 = {i0:.2f} A: success probability {100 * p:.1f} %")

# %% tags=["figure"]
du.magpend.plot(x="i0", y="none")

# %% [markdown]
# ## 3. A figure of the paper
#
# Fig. 4: the type of the equilibrium over the coil currents, from the eigenfrequencies
# (5), checked against the Hessian of (4) (`sweep reproduce --fig 4` writes the same).

# %% tags=["figure"]
fig4 = reproduce([4], "outputs/tutorial")[0]
for row in fig4.rows:
    print("agrees" if row.agrees else "note  ", "|", row.ours)
Image(filename=f"outputs/tutorial/{fig4.pngs[0]}")
