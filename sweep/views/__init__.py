"""sweep.views: what people look at: basin maps, the control-cost view, time histories, the
paper's figures (phase portraits, the equilibrium types) and the reproduction report, one
trajectory (`sweep simulate`), one point of a store, and the labels and units they all print.

Draws and reports only: the physics is ``kernels``', the numbers come from stores and from
``sweep.engine.batch``. May import: sweep.engine, sweep.store, sweep.config, kernels; matplotlib
only inside the functions that draw.
"""
