"""The CPU model numba tunes its code for, and its SLP vectoriser, chosen when jamjax is imported.

numba compiles for the host's CPU model (``llvmlite.binding.get_host_cpu_name()``) and instruction
set. On AMD Zen 3 (LLVM's ``znver3``) LLVM's cost model judges no loop with a float64 division worth
vectorising, so the numba DEM's pair law (:func:`jamjax.dem.kernel_law.law_block`: five divisions
and two square roots a pair) runs one pair at a time. Tuned for the ``skylake`` model, with the
host's own instruction set (what the code may use is unchanged: AVX2, FMA, ...), the same loop runs
four pairs per instruction and the DEM time step is 1.2x faster (measured on Zen 3,
docs/performance.md). The bits are the same: without fast-math a vector lane does the scalar
operations in the scalar order (``tests/test_numba_cpu.py`` runs both builds and compares).

numba also leaves LLVM's SLP vectoriser off (``NUMBA_SLP_VECTORIZE=0``; clang runs it at -O2), which
packs independent scalar operations, such as the x and y components of a particle or a pair, into one
instruction. On Zen 3 it makes the FIRE kernel's iteration about 1.1x faster (which of its loops gain
was not taken apart) and leaves the DEM time step as it was (docs/performance.md); the bits are
again the same, for the same reason.

Importing jamjax therefore sets ``NUMBA_CPU_NAME`` from :data:`TUNED` and ``NUMBA_SLP_VECTORIZE=1``
for the hosts of :data:`SLP`, before numba compiles anything, unless the user has set that variable
(kept as it is) or ``JAMJAX_NUMBA_CPU=host`` (numba's own choices). Both go into ``os.environ``, so
child processes inherit them. When numba has already compiled something in this process both
choices are left alone: the CPU model is fixed at the first compilation, and the SLP switch (which
numba reads at each compilation) is left as it is too, so that a process does not mix builds.
numba's on-disk cache keys every kernel by the CPU model and features, so builds for either model
never mix; it does not key them by the SLP switch: a kernel cached with the switch off serves the
same bits without the gain, and one cached with it on keeps its build when the switch is turned
off, until the cache is deleted (``__pycache__/*.nbi``, ``*.nbc``). ``jamjax.NUMBA_SLP`` is the
switch at import, what numba compiles from then on.
"""

from __future__ import annotations

import os
import sys

# host CPU models (LLVM's names) whose cost model leaves the DEM's pair law scalar, and the model
# numba tunes for there instead; only models measured are listed
TUNED = {"znver3": "skylake"}
# host CPU models where LLVM's SLP vectoriser is turned on (measured ones only)
SLP = frozenset({"znver3"})
OPT_OUT = "JAMJAX_NUMBA_CPU"


def _decided(variable: str, environ, compiled: bool) -> bool:
    """Whether numba's ``variable`` is not jamjax's to set: the user set it or opted out
    (``JAMJAX_NUMBA_CPU=host``), or numba has compiled in this process already."""
    return variable in environ or environ.get(OPT_OUT, "auto") == "host" or compiled


def choose(host: str, environ, compiled: bool) -> str | None:
    """The model to tune for on a ``host`` CPU model, or None to leave numba's choice alone."""
    return None if _decided("NUMBA_CPU_NAME", environ, compiled) else TUNED.get(host)


def choose_slp(host: str, environ, compiled: bool) -> bool:
    """Whether to turn numba's SLP vectoriser on for a ``host`` CPU model."""
    return not _decided("NUMBA_SLP_VECTORIZE", environ, compiled) and host in SLP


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
    """Set ``NUMBA_CPU_NAME`` where :func:`choose` says so and ``NUMBA_SLP_VECTORIZE`` where
    :func:`choose_slp` does; returns the model numba tunes for."""
    value = os.environ.get(OPT_OUT, "auto")
    if value not in ("auto", "host"):
        import warnings

        warnings.warn(f"{OPT_OUT} = {value!r} is not 'auto' or 'host': numba keeps its own CPU model", stacklevel=2)
        os.environ[OPT_OUT] = "host"
    host = host_model()
    compiled = _numba_has_compiled()
    model = choose(host, os.environ, compiled)
    slp = choose_slp(host, os.environ, compiled)
    config = sys.modules.get("numba.core.config")  # numba imported already: it read its settings
    if model is not None:
        os.environ["NUMBA_CPU_NAME"] = model
        if config is not None:
            config.CPU_NAME = model
    if slp:
        os.environ["NUMBA_SLP_VECTORIZE"] = "1"
        if config is not None:
            config.SLP_VECTORIZE = 1
    return os.environ.get("NUMBA_CPU_NAME", host)


def slp_on() -> bool:
    """Whether numba compiles with its SLP vectoriser in this process (its config, or the environment
    variable as numba reads it: an integer, anything else 0)."""
    config = sys.modules.get("numba.core.config")
    if config is not None:
        return bool(config.SLP_VECTORIZE)
    try:
        return int(os.environ.get("NUMBA_SLP_VECTORIZE", "0")) != 0
    except ValueError:
        return False
