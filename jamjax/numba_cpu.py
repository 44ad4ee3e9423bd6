"""The CPU model numba tunes its code for, chosen when jamjax is imported.

numba compiles for the host's CPU model (``llvmlite.binding.get_host_cpu_name()``) and instruction
set. On AMD Zen 3 (LLVM's ``znver3``) LLVM's cost model judges no loop with a float64 division worth
vectorising, so the numba DEM's pair law (:func:`jamjax.dem.kernel_law.law_block`: five divisions
and two square roots a pair) runs one pair at a time. Tuned for the ``skylake`` model, with the
host's own instruction set (what the code may use is unchanged: AVX2, FMA, ...), the same loop runs
four pairs per instruction and the DEM time step is 1.2x faster (measured on Zen 3,
docs/performance.md). The bits are the same: without fast-math a vector lane does the scalar
operations in the scalar order (``tests/test_numba_cpu.py`` runs both builds and compares).

Importing jamjax therefore sets ``NUMBA_CPU_NAME`` from :data:`TUNED` for the hosts listed there,
before numba compiles anything, unless the user has set ``NUMBA_CPU_NAME`` (kept as it is) or
``JAMJAX_NUMBA_CPU=host`` (numba's own choice). When numba has already compiled something in this
process the choice is left alone: the model of a process is fixed at its first compilation. numba's
on-disk cache keys every kernel by the CPU model and features, so builds for either model never mix.
"""

from __future__ import annotations

import os
import sys

# host CPU models (LLVM's names) whose cost model leaves the DEM's pair law scalar, and the model
# numba tunes for there instead; only models measured are listed
TUNED = {"znver3": "skylake"}
OPT_OUT = "JAMJAX_NUMBA_CPU"


def choose(host: str, environ, compiled: bool) -> str | None:
    """The model to tune for on a ``host`` CPU model, or None to leave numba's choice alone."""
    if "NUMBA_CPU_NAME" in environ or environ.get(OPT_OUT, "auto") == "host" or compiled:
        return None
    return TUNED.get(host)


def _numba_has_compiled() -> bool:
    """Whether numba's CPU target exists in this process (made at the first ``@njit`` or compile)."""
    registry = sys.modules.get("numba.core.registry")
    return registry is not None and "_toplevel_target_context" in vars(registry.cpu_target)


def host_model() -> str:
    """LLVM's name for this machine's CPU model ("" when llvmlite cannot say)."""
    try:
        import llvmlite.binding as ll

        return ll.get_host_cpu_name()
    except Exception:  # noqa: BLE001 - no llvmlite, or an exotic platform: leave numba alone
        return ""


def apply() -> str:
    """Set ``NUMBA_CPU_NAME`` where :func:`choose` says so; returns the model numba tunes for."""
    value = os.environ.get(OPT_OUT, "auto")
    if value not in ("auto", "host"):
        import warnings

        warnings.warn(f"{OPT_OUT} = {value!r} is not 'auto' or 'host': numba keeps its own CPU model", stacklevel=2)
        os.environ[OPT_OUT] = "host"
    host = host_model()
    model = choose(host, os.environ, _numba_has_compiled())
    if model is not None:
        os.environ["NUMBA_CPU_NAME"] = model
        config = sys.modules.get("numba.core.config")  # numba imported already: it read its settings
        if config is not None:
            config.CPU_NAME = model
    return os.environ.get("NUMBA_CPU_NAME", host)
