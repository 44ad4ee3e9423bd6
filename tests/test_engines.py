"""The one engine resolver (jamjax.engines): what "auto" picks, the environment override, the
L-BFGS swap, and the reason it gives for each."""

import jax
import pytest

import jamjax
from jamjax.engines import ENV, neighbor_builder, resolve_engine


@pytest.fixture(autouse=True)
def _no_override(monkeypatch):
    for var in ENV.values():
        monkeypatch.delenv(var, raising=False)


@pytest.mark.parametrize("kind", ["dem", "minimize"])
def test_auto_is_numba_on_a_cpu_backend_and_says_why(kind):
    want = "numba" if jax.default_backend() == "cpu" else "jax"
    for requested in (None, "auto"):
        engine, reason = resolve_engine(requested, kind=kind)
        assert engine == want and reason.startswith("auto: JAX runs on")


@pytest.mark.parametrize("kind", ["dem", "minimize"])
def test_an_engine_asked_for_is_taken(kind):
    for e in ("jax", "numba"):
        assert resolve_engine(e, kind=kind) == (e, f"engine = {e!r} asked for")


@pytest.mark.parametrize("kind, var", sorted(ENV.items()))
def test_the_environment_overrides_auto_only(monkeypatch, kind, var):
    monkeypatch.setenv(var, "jax")
    assert resolve_engine("auto", kind=kind) == ("jax", f"auto: {var} = 'jax'")
    assert resolve_engine("numba", kind=kind)[0] == "numba"
    monkeypatch.setenv(var, "fortran")
    with pytest.raises(jamjax.InputError, match=var):
        resolve_engine(None, kind=kind)


def test_lbfgs_runs_on_jax_and_the_reason_says_so():
    for requested in ("numba", "auto", "jax"):
        engine, reason = resolve_engine(requested, kind="minimize", minimizer="lbfgs")
        assert engine == "jax" and "lbfgs" in reason and repr(requested) in reason
    assert neighbor_builder("numba") == "numba" and neighbor_builder("jax") == "jax"


def test_unknown_values_are_refused_with_the_value():
    with pytest.raises(jamjax.InputError, match="'cuda'"):
        resolve_engine("cuda", kind="dem")
    with pytest.raises(jamjax.InputError, match="'newton'"):
        resolve_engine("jax", kind="minimize", minimizer="newton")
