"""Building workbench's C++ sources: cached by content; where a library cannot be built, a
warning with the reason and None (the Python twins run); WORKBENCH_NATIVE chooses."""

import shutil
from pathlib import Path

import pytest

from workbench import native


@pytest.fixture(autouse=True)
def _fresh_warnings():
    native._warn_once.cache_clear()   # each test sees its own warnings

SOURCE = Path(native.__file__).parent / "platforms" / "box_qp.cpp"
needs_gxx = pytest.mark.skipif(shutil.which("g++") is None, reason="no g++ here")


@needs_gxx
def test_build_is_cached_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path))
    assert native.build(SOURCE, key=b"a") is not None
    assert native.build(SOURCE, key=b"a") is not None
    assert native.build(SOURCE, key=b"b") is not None
    libraries = sorted(p.name for p in (tmp_path / "native").iterdir())
    assert len(libraries) == 2 and all(n.startswith("box_qp-") and n.endswith(".so") for n in libraries)


@needs_gxx
def test_a_failed_build_gives_none_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("WORKBENCH_CACHE", str(tmp_path / "cache"))
    broken = tmp_path / "broken.cpp"
    broken.write_text("this is not C++\n")
    with pytest.warns(RuntimeWarning, match="building broken.cpp failed:\n.*error"):
        assert native.build(broken) is None
    assert list((tmp_path / "cache" / "native").iterdir()) == []
    monkeypatch.setenv("WORKBENCH_NATIVE", "require")
    with pytest.raises(native.NativeUnavailable,
                       match="WORKBENCH_NATIVE=require: building broken.cpp failed"):
        native.build(broken)


def test_no_compiler_or_an_unwritable_cache_gives_none(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("WORKBENCH_CACHE", str(blocker))   # nothing can be created below a file
    with pytest.warns(RuntimeWarning, match="cannot"):
        assert native.build(SOURCE, key=b"unwritable") is None
        assert native.write_source("int x;\n", "x.c") is None
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
        assert native.build(SOURCE) is None


def test_native_off_builds_nothing_and_a_bad_mode_is_named(monkeypatch):
    monkeypatch.setenv("WORKBENCH_NATIVE", "off")
    assert native.build(SOURCE) is None
    monkeypatch.setenv("WORKBENCH_NATIVE", "sometimes")
    with pytest.raises(native.NativeUnavailable, match="WORKBENCH_NATIVE must be one of auto, off, require"):
        native.build(SOURCE)


def test_the_ruckig_wheel_ships_what_the_compiled_parts_build_against():
    include, library = native.ruckig_build_args()
    assert (Path(include[2:]) / "ruckig" / "ruckig.hpp").is_file() and Path(library).name == "libruckig.a"


def test_without_compiled_parts_the_robot_chain_gives_the_same_run(monkeypatch):
    """A machine without g++: every compiled loop falls back to its Python twin and the run
    holds. Not to round-off over the whole run: the Python box least squares solves with LAPACK,
    the compiled one by its own elimination (equal to ~1e-15 per problem, tests/test_serial_robot.py),
    and the IK's discrete decisions (active bounds, braking) amplify such differences."""
    import numpy as np
    from conftest import ROOT

    from workbench.chain import run_study
    from workbench.platforms import box_qp, ik_native
    from workbench.study import load_study
    from workbench.tracking import ruckig_native

    study = load_study(ROOT / "studies" / "cms_lateral_step.toml")
    signal = study.load_signal()
    short = signal.head(500)
    compiled = run_study(study, short)
    for module, name in ((ruckig_native, "load"), (box_qp, "_library")):
        monkeypatch.setattr(module, name, lambda *args: None)
    monkeypatch.setattr(ik_native, "load", lambda fn: None)
    python = run_study(study, short)
    q_python, q_compiled = python.realisation.motion.position, compiled.realisation.motion.position
    np.testing.assert_allclose(q_python[:30], q_compiled[:30], rtol=0, atol=1e-12)
    np.testing.assert_allclose(q_python, q_compiled, rtol=0, atol=0.02)
    assert python.limits_passed and compiled.limits_passed
    assert ("compiled" in compiled.realisation.code_path["ik"]
            and "Python" in python.realisation.code_path["ik"])
