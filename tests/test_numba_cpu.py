"""The CPU model numba tunes for (jamjax.numba_cpu): the rule, and the same bits from both builds."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from jamjax import numba_cpu


def test_the_rule_tunes_listed_hosts_only_and_respects_the_user():
    assert numba_cpu.choose("znver3", {}, compiled=False) == "skylake"
    assert numba_cpu.choose("sapphirerapids", {}, compiled=False) is None
    assert numba_cpu.choose("znver3", {"NUMBA_CPU_NAME": "generic"}, compiled=False) is None
    assert numba_cpu.choose("znver3", {numba_cpu.OPT_OUT: "host"}, compiled=False) is None
    assert numba_cpu.choose("znver3", {numba_cpu.OPT_OUT: "auto"}, compiled=False) == "skylake"
    assert numba_cpu.choose("znver3", {}, compiled=True) is None  # too late: the model is fixed


def _python(code: str, **env) -> str:
    e = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", numba_cpu.OPT_OUT)}
    e.update(env)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=e, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


def test_importing_jamjax_sets_the_model_of_this_host():
    host = numba_cpu.host_model()
    code = "import os, jamjax; print(jamjax.NUMBA_CPU, os.environ.get('NUMBA_CPU_NAME'))"
    want = numba_cpu.TUNED.get(host)
    assert _python(code) == f"{want or host} {want}"
    assert _python(code, **{numba_cpu.OPT_OUT: "host"}) == f"{host} None"
    assert _python(code, NUMBA_CPU_NAME="znver3") == "znver3 znver3"


DEM_RUN = """
    import sys, numpy as np, numba as nb
    from jamjax import dem, packing
    from jamjax.dem import kernel_law as kl
    p = packing.ordered(packing.random_packing(300, 0.84, seed=3))
    rng = np.random.default_rng(3)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5), engine="numba")
    st = dem.stack([sim.init(p.positions, velocity=0.05 * rng.normal(size=(300, 2)), omega=0.05 * rng.normal(size=300))])
    st = sim.shear(sim.run(st, 300), 10, 1e-4, 20)
    np.savez(sys.argv[1], x=np.asarray(st.position), v=np.asarray(st.velocity), w=np.asarray(st.omega),
             h=np.asarray(st.contacts.history))
    law = nb.njit(error_model="numpy")(kl.law_block.py_func)  # a fresh build (cached code has no assembly)
    pair, res = np.zeros((5, 64)), np.zeros((5, 64))
    law(0, 64, pair, np.ones(64), np.ones(64), np.zeros((2, 64)), res, np.asarray(sim.params.vector()), True, True)
    asm = law.inspect_asm(law.signatures[0])
    print(sum("vdivpd" in ln and "ymm" in ln for ln in asm.splitlines()))
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the CPU models named are x86-64 ones")
def test_the_vectorised_build_gives_the_scalar_builds_bits(tmp_path):
    """Tuned for skylake the pair law runs four pairs per instruction; the reference build is tuned
    for znver3 with LLVM's loop vectoriser off (scalar on any host). Each build compiles afresh into
    its own cache folder (numba's cache keys kernels by CPU model and features, not by the
    vectoriser switch). 300 DEM steps and 10 shear cycles: the same bits."""
    import llvmlite.binding as ll

    if not ll.get_host_cpu_features().get("avx2", False):
        pytest.skip("no AVX2 on this host")
    code = textwrap.dedent(DEM_RUN)
    builds = {
        "vector": {"NUMBA_CPU_NAME": "skylake"},
        "scalar": {"NUMBA_CPU_NAME": "znver3", "NUMBA_LOOP_VECTORIZE": "0"},
    }
    vec = {}
    for name, env in builds.items():
        out = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / f"{name}.npz")],
            env={**os.environ, **env, "NUMBA_CACHE_DIR": str(tmp_path / f"cache-{name}")},
            capture_output=True, text=True,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr[-2000:]
        vec[name] = int(out.stdout.strip().splitlines()[-1])
    assert vec["vector"] > 0 and vec["scalar"] == 0, vec
    a, b = np.load(tmp_path / "vector.npz"), np.load(tmp_path / "scalar.npz")
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
    assert np.abs(a["h"]).max() > 0  # frictional contacts with tangential history were stepped
