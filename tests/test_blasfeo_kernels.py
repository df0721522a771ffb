"""workbench/optimal/blasfeo_kernels.cpp: three of BLASFEO's panel-major kernels built for this
CPU, loaded before the casadi wheel's BLASFEO so that fatrop's Riccati recursion runs them. Each
is held to the wheel's own kernel (found through the wheel library's handle, which resolves its
own definition) on random panels, every offset, length 0 to 45, alpha and beta of 0, 1 and
others; and a fresh process' fatrop solve must run them."""

from __future__ import annotations

import ctypes
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from workbench import native
from workbench.optimal import fatrop_native

pytestmark = pytest.mark.skipif(native.for_this_cpu()[0] == () or native.mode() == "off",
                                reason="needs a C++ compiler")

D = ctypes.POINTER(ctypes.c_double)


def _pointer(a: np.ndarray):
    return a.ctypes.data_as(D)


def _pair(name: str):
    """(the wheel's kernel, this CPU's) of ``name``; this CPU's loaded first, as fatrop_native
    does (a BLASFEO loaded before it binds its calls to its own kernels, for the process' life)."""
    ours = fatrop_native.kernel_library()
    wheel = ctypes.CDLL(str(fatrop_native._casadi_folder() / "libblasfeo.so"))
    assert ours is not None
    functions = getattr(wheel, name), getattr(ours, name)
    address = lambda f: ctypes.cast(f, ctypes.c_void_p).value
    assert address(functions[0]) != address(functions[1])
    return functions


def _scalars(rng, case: int):
    """Pointers to alpha and beta, and their values."""
    alpha = (1.0, -0.7, rng.normal())[case % 3]
    beta = (0.0, 1.0, rng.normal(), -1.0)[case % 4]
    return ctypes.byref(ctypes.c_double(alpha)), ctypes.byref(ctypes.c_double(beta)), alpha, beta


def _close(wheel: np.ndarray, ours: np.ndarray, scale: np.ndarray) -> None:
    assert np.all(np.abs(wheel - ours) <= 1e-14 * (1.0 + scale)), (wheel, ours)


def test_dgemm_nt_4x4_is_the_wheels():
    """D = beta C + alpha A B^T, A and B 4 x k panels."""
    wheel, ours = _pair("kernel_dgemm_nt_4x4_lib4")
    rng = np.random.default_rng(1)
    for case in range(400):
        k = case % 46
        a, b, c = rng.normal(size=4 * k), rng.normal(size=4 * k), rng.normal(size=16)
        alpha, beta, _, _ = _scalars(rng, case)
        outs = np.full(16, np.nan), np.full(16, np.nan)
        for f, out in zip((wheel, ours), outs, strict=True):
            f(k, alpha, _pointer(a), _pointer(b), beta, _pointer(c), _pointer(out))
        scale = np.abs(a.reshape(k, 4)).T @ np.abs(b.reshape(k, 4)) if k else np.zeros((4, 4))
        _close(*outs, scale.T.ravel() + np.abs(c))


def test_dgemv_n_4_is_the_wheels():
    """z = beta y + alpha A x, A a 4 x k panel."""
    wheel, ours = _pair("kernel_dgemv_n_4_lib4")
    rng = np.random.default_rng(2)
    for case in range(400):
        k = case % 46
        a, x, y = rng.normal(size=4 * k), rng.normal(size=k), rng.normal(size=4)
        alpha, beta, _, _ = _scalars(rng, case)
        outs = np.full(4, np.nan), np.full(4, np.nan)
        for f, out in zip((wheel, ours), outs, strict=True):
            f(k, alpha, _pointer(a), _pointer(x), beta, _pointer(y), _pointer(out))
        _close(*outs, np.abs(a.reshape(k, 4)).T @ np.abs(x) + np.abs(y) if k else np.abs(y))


def test_dgemv_t_4_is_the_wheels_at_every_offset():
    """z = beta y + alpha A^T x, A k x 4 from row ``offset`` of its first panel, panels 4 sda
    doubles apart."""
    wheel, ours = _pair("kernel_dgemv_t_4_lib4")
    rng = np.random.default_rng(3)
    for case in range(800):
        offset, sda, k = case % 4, 4 + case % 7, (case // 4) % 46
        n_panels = 1 + (offset + k) // 4
        panels = rng.normal(size=4 * sda * n_panels)
        x, y = rng.normal(size=k), rng.normal(size=4)
        alpha, beta, alpha_value, beta_value = _scalars(rng, case)
        start = panels[offset:]                                  # A points at its first row
        outs = np.full(4, np.nan), np.full(4, np.nan)
        for f, out in zip((wheel, ours), outs, strict=True):
            f(k, alpha, offset, _pointer(start), sda, _pointer(x), beta, _pointer(y), _pointer(out))
        rows = offset + np.arange(k)
        matrix = np.array([[panels[(r // 4) * 4 * sda + r % 4 + 4 * j] for j in range(4)] for r in rows])
        scale = np.abs(matrix).T @ np.abs(x) if k else np.zeros(4)
        _close(*outs, scale + np.abs(y))
        if k:   # and both are the product itself
            _close(outs[1], beta_value * y + alpha_value * matrix.T @ x, scale + np.abs(y))


def test_a_beta_of_zero_still_reads_c_as_the_wheel_does():
    """BLASFEO forms beta C whatever beta is: a NaN in C reaches D even with beta = 0."""
    wheel, ours = _pair("kernel_dgemm_nt_4x4_lib4")
    a, b, c = np.ones(8), np.ones(8), np.zeros(16)
    c[5] = np.nan
    alpha, beta = ctypes.c_double(1.0), ctypes.c_double(0.0)
    outs = np.zeros(16), np.zeros(16)
    for f, out in zip((wheel, ours), outs, strict=True):
        f(2, ctypes.byref(alpha), _pointer(a), _pointer(b), ctypes.byref(beta), _pointer(c), _pointer(out))
    assert np.array_equal(np.isnan(outs[0]), np.isnan(outs[1])) and np.isnan(outs[1][5])


def test_a_fatrop_solve_runs_them_and_says_so():
    """In a fresh process (BLASFEO not yet loaded), the optimum's fatrop solve calls these kernels,
    and its code path says so."""
    script = textwrap.dedent("""
        from conftest import ROOT
        from workbench.optimal import fatrop_native
        from workbench.optimal.problem import optimize_study
        from workbench.study import load_study
        study = load_study(ROOT / "studies" / "pneumatic_3dof_monza.toml")
        result = optimize_study(study, study.optimize, study.load_signal().head(101))
        print(fatrop_native.kernel_calls() > 0, result.converged)
        print(result.code_path)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=Path(__file__).parent, check=True, timeout=600)
    ran, path = out.stdout.splitlines()
    assert ran == "True True"
    assert path.endswith("BLASFEO's dgemm/dgemv kernels built for this CPU")
