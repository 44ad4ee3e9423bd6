"""The numba engines' constants equal their one definition: the DEM parameter order
(``DEMParams`` / ``params.NUMBERS``), the status bits (``Status``), FIRE's defaults
(``jamjax.minimize.fire.DEFAULTS``) and the FIRE kernels' parameter vector. Each test fails if one side is
edited alone, and the compiled values (numba's on-disk cache) are checked as well as the source."""

import dataclasses
import inspect

import numpy as np
import pytest

from jamjax import minimize
from jamjax.dem import DEMParams, Status, kernel, kernel_host
from jamjax.dem.params import NUMBERS
from jamjax.minimize import fire, fire_kernel

# distinct values, so that a wrong index reads a wrong number
DISTINCT = DEMParams(kn=2.5, kt=1.75, gn=3.25, gt=1.125, mu=0.625, eta=2.875, dt=0.0075, skin=0.3125)


def test_the_parameter_order_is_the_field_order_of_DEMParams():
    fields = [f.name for f in dataclasses.fields(DEMParams) if f.name != "frictional"]
    assert list(NUMBERS) == fields
    assert DISTINCT.vector().tolist() == [getattr(DISTINCT, k) for k in fields]


def test_the_kernel_indices_read_the_parameter_they_name():
    prm = kernel_host.Model(DISTINCT, np.array([0.5, 0.7]), np.ones(2), 0, 0).prm
    for name in NUMBERS:
        assert getattr(kernel, name.upper()) == NUMBERS.index(name)
        assert prm[getattr(kernel, name.upper())] == getattr(DISTINCT, name), name
    assert prm.shape == (len(NUMBERS),)


def test_the_kernel_status_bits_are_Status():
    for bit in (Status.OVERFLOW, Status.LOST_CONTACT, Status.NONFINITE):
        assert getattr(kernel, bit.name) == int(bit)


def test_the_compiled_kernel_holds_the_constants_of_the_source():
    indices, bits = kernel.compiled_constants()
    assert indices == tuple(NUMBERS.index(k) for k in ("kn", "kt", "gn", "gt", "mu", "eta", "dt", "skin"))
    assert bits == (int(Status.OVERFLOW), int(Status.LOST_CONTACT), int(Status.NONFINITE))


def _defaults(fn, names):
    params = inspect.signature(fn).parameters
    return {k: params[k].default for k in names}


def test_fire_defaults_are_written_once():
    d = fire.DEFAULTS._asdict()
    assert _defaults(fire.fire, d) == d
    # FireKernel leaves n_min and alpha_start to the variant (None), then takes DEFAULTS'
    kk = {k: v for k, v in d.items() if k not in ("n_min", "alpha_start")}
    assert _defaults(fire_kernel.FireKernel.__init__, kk) == kk
    assert _defaults(minimize.Minimizer.__init__, ["f_tol", "dt_max"]) == {"f_tol": d["f_tol"], "dt_max": d["dt_max"]}


@pytest.mark.parametrize("variant", ["fire", "fire2"])
def test_the_fire_kernel_vector_holds_the_defaults_at_their_indices(variant):
    from jamjax.minimize import _fire_numba as fn

    d = fire.DEFAULTS
    k = fire_kernel.FireKernel(skin=0.4, variant=variant)
    two = fire_kernel.FIRE2_DEFAULTS
    want = {
        "f_tol_sq": d.f_tol**2,
        "half_skin_sq": 0.2**2,
        "max_step": d.max_step,
        "dt_max": d.dt_max,
        "f_inc": d.f_inc,
        "f_dec": d.f_dec,
        "alpha_start": two["alpha_start"] if variant == "fire2" else d.alpha_start,
        "f_alpha": d.f_alpha,
        "epsilon": 1.0,
        "n_min": two["n_min"] if variant == "fire2" else d.n_min,
        "dt_min": two["dt_min_factor"] * d.dt_start,
        "initial_delay": 1.0,
    }
    assert sorted(fn.PRM) == sorted(want) and k.prm.shape == (len(fn.PRM),)
    for name, value in want.items():
        assert getattr(fn, name.upper()) == fn.PRM.index(name)
        assert k.prm[getattr(fn, name.upper())] == value, name
    assert (k.dt_start, k.alpha_start) == (d.dt_start, want["alpha_start"])
