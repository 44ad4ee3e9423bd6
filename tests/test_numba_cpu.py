"""The CPU model numba tunes for and its SLP vectoriser (jamjax.numba_cpu): the rules, and the same
bits from every build."""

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
    assert numba_cpu.choose_slp("znver3", {}, compiled=False)
    assert not numba_cpu.choose_slp("sapphirerapids", {}, compiled=False)
    assert not numba_cpu.choose_slp("znver3", {"NUMBA_SLP_VECTORIZE": "0"}, compiled=False)
    assert not numba_cpu.choose_slp("znver3", {numba_cpu.OPT_OUT: "host"}, compiled=False)
    assert not numba_cpu.choose_slp("znver3", {}, compiled=True)


def _python(code: str, **env) -> str:
    e = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_SLP_VECTORIZE", numba_cpu.OPT_OUT)}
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
    code = "import jamjax, numba; print(jamjax.NUMBA_SLP, numba.config.SLP_VECTORIZE)"
    on = host in numba_cpu.SLP
    assert _python(code) == f"{on} {int(on)}"
    assert _python(code, NUMBA_SLP_VECTORIZE="0") == "False 0"
    assert _python(code, NUMBA_SLP_VECTORIZE="1") == "True 1"
    assert _python(code, **{numba_cpu.OPT_OUT: "host"}) == "False 0"


DEM_RUN = """
    import re, sys, numpy as np, numba as nb
    from jamjax import dem, packing
    from jamjax.dem import kernel_law as kl
    p = packing.ordered(packing.random_packing(300, 0.84, seed=3))
    rng = np.random.default_rng(3)
    sim = dem.simulator(p.radii, p.side, dem.DEMParams(mu=0.5), engine="numba")
    st = dem.stack([sim.init(p.positions, velocity=0.05 * rng.normal(size=(300, 2)), omega=0.05 * rng.normal(size=300))])
    st = sim.shear(sim.run(st, 300), 10, 1e-4, 20)
    from jamjax.cell import to_cartesian
    from jamjax.minimize import Minimizer
    from jamjax.neighbors import NeighborManager
    q = packing.random_packing(400, 0.86, seed=4)
    nm = NeighborManager(q.radii, mode="cell-list", builder="numba")
    mz = Minimizer(q.radii, 1e-12, 200_000, nm, engine="numba", dt_max=0.6)
    res = mz.minimize_one(np.asarray(to_cartesian(np.asarray(q.positions), q.side, 0.01)), q.side, 0.01)
    assert res.converged[0] and res.iterations[0] > 100
    np.savez(sys.argv[1], x=np.asarray(st.position), v=np.asarray(st.velocity), w=np.asarray(st.omega),
             h=np.asarray(st.contacts.history), fire=np.asarray(res.x), its=np.asarray(res.iterations))
    law = nb.njit(error_model="numpy")(kl.law_block.py_func)  # a fresh build (cached code has no assembly)
    pair, res = np.zeros((5, 64)), np.zeros((5, 64))
    law(0, 64, pair, np.ones(64), np.ones(64), np.zeros((2, 64)), res, np.asarray(sim.params.vector()), True, True)
    asm = law.inspect_asm(law.signatures[0])
    from jamjax.minimize import _fire_forces
    kick = nb.njit(_fire_forces.kick_range.py_func)  # FIRE's half kick: scalar unless SLP packs x and y
    kick(0, 8, np.zeros((8, 2)), np.zeros((8, 2)), np.zeros((8, 2)), 0.1, np.zeros((8, 2)), np.zeros(4))
    packed = len(re.findall(r"\\bv\\w+pd\\s+%xmm", kick.inspect_asm(kick.signatures[0])))
    print(sum("vdivpd" in ln and "ymm" in ln for ln in asm.splitlines()), packed, nb.config.SLP_VECTORIZE)
"""


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the CPU models named are x86-64 ones")
def test_the_vectorised_build_gives_the_scalar_builds_bits(tmp_path):
    """Tuned for skylake the pair law runs four pairs per instruction; the reference build is tuned
    for znver3 with LLVM's loop and SLP vectorisers off (scalar on any host); a third build adds the
    SLP vectoriser to the first. Each build compiles afresh into its own cache folder (numba's cache
    keys kernels by CPU model and features, not by the vectoriser switches), the three at once. 300 DEM steps and 10
    shear cycles, and a FIRE minimisation on the numba engine's skin-bounded list: the same bits."""
    import llvmlite.binding as ll

    if not ll.get_host_cpu_features().get("avx2", False):
        pytest.skip("no AVX2 on this host")
    code = textwrap.dedent(DEM_RUN)
    builds = {
        "vector": {"NUMBA_CPU_NAME": "skylake", "NUMBA_SLP_VECTORIZE": "0"},
        "scalar": {"NUMBA_CPU_NAME": "znver3", "NUMBA_LOOP_VECTORIZE": "0", "NUMBA_SLP_VECTORIZE": "0"},
        "slp": {"NUMBA_CPU_NAME": "skylake", "NUMBA_SLP_VECTORIZE": "1"},
    }
    runs = {  # the three builds compile at once (each is minutes of compiling on one core)
        name: subprocess.Popen(
            [sys.executable, "-c", code, str(tmp_path / f"{name}.npz")],
            env={**os.environ, **env, "NUMBA_CACHE_DIR": str(tmp_path / f"cache-{name}")},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, env in builds.items()
    }
    vec, packed, slp = {}, {}, {}
    try:
        for name, run in runs.items():
            stdout, stderr = run.communicate()
            assert run.returncode == 0, stderr[-2000:]
            vec[name], packed[name], slp[name] = (int(v) for v in stdout.strip().splitlines()[-1].split())
    finally:  # a failed build leaves no other compiling on
        for run in runs.values():
            if run.poll() is None:
                run.kill()
                run.wait()
    assert vec["vector"] > 0 and vec["slp"] > 0 and vec["scalar"] == 0, vec
    assert slp == {"vector": 0, "scalar": 0, "slp": 1}, slp  # the switch as each build ran
    assert packed["slp"] > packed["vector"], packed  # and SLP did pack the half kick's x and y
    a = np.load(tmp_path / "scalar.npz")
    for name in ("vector", "slp"):
        b = np.load(tmp_path / f"{name}.npz")
        for k in a.files:
            assert np.array_equal(a[k], b[k]), (name, k)
    assert np.abs(a["h"]).max() > 0  # frictional contacts with tangential history were stepped
