"""FIRE's constants (Bitzek, Koskinen, Gaehler, Moseler, Gumbsch, PRL 97, 170201 (2006), their
recommended values): the one place they are written, for the frictionless minimiser
(:data:`jamjax.minimize.fire.DEFAULTS`) and FIRE on the DEM dynamics
(:class:`jamjax.dem.relax.FireParams`)."""

N_MIN = 5  # uphill-free iterations before the step grows
F_INC = 1.1  # step growth
F_DEC = 0.5  # step cut on an uphill step
ALPHA_START = 0.1  # mixing at a (re)start
F_ALPHA = 0.99  # mixing decay
