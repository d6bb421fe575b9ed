"""rfc.native: Pinocchio's C++ through rfc's C ABI equals the Pinocchio Python API.

For the paper's SCARA plant and the UR5 (rfc/experiments/ur5.toml), built as rfc builds
them, at 50 random states: tip position and velocity, ABA, the frame Jacobian and pose, the
joint torque regressor, from Python (ctypes) and from an @njit function; the model the C++
side loaded serializes back to the Python model's text; and a build that cannot run warns
once and returns None. Skipped, with the reason, only when the library cannot be built
(scripts/test.sh builds it first, through scripts/_env.sh).
"""

from __future__ import annotations

import os
import stat
import warnings

import numpy as np
import pinocchio as pin
import pytest

from rfc import config, native
from rfc.experiments import PAPER_TOML
from rfc.native import _build as nbuild
from rfc.setup import build

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
UR5_TOML = PAPER_TOML.with_name("ur5.toml")
N_STATES = 50
RTOL = 1e-12


def _lib_or_skip():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lib = native.load()
    if lib is None:
        why = "; ".join(str(x.message) for x in w) or "rfc.native.load() returned None"
        pytest.skip(f"the native library is unavailable: {why}")
    return lib


@pytest.fixture(scope="module", params=[("scara", PAPER_TOML), ("ur5", UR5_TOML)], ids=["scara", "ur5"])
def arm(request):
    _lib_or_skip()
    setup = build(config.load(request.param[1]))
    return {"name": request.param[0], "setup": setup,
            "plant": native.NativeModel(setup.plant.model), "known": native.NativeModel(setup.known.model)}


def _states(robot, n=N_STATES, seed=1):
    rng = np.random.default_rng(seed)
    eff = np.where(np.isfinite(robot.effort_limit) & (robot.effort_limit > 0), robot.effort_limit, 10.0)
    for _ in range(n):
        q, v, _, a = robot.random_state(rng)
        yield q, v, rng.uniform(-eff, eff), a


def _close(c, py, what):
    """Equal to round-off: relative 1e-12 of the largest entry (entries near 0 are judged on
    that scale, not on their own)."""
    scale = max(1.0, float(np.max(np.abs(py))))
    np.testing.assert_allclose(c, py, rtol=RTOL, atol=RTOL * scale, err_msg=what)


def test_model_is_the_same_on_both_sides(arm):
    s = arm["setup"]
    for nm, robot in ((arm["plant"], s.plant), (arm["known"], s.known)):
        m = robot.model
        assert (nm.nq, nm.nv, nm.njoints, nm.nframes) == (m.nq, m.nv, m.njoints, m.nframes)
        assert nm.frame_names() == [f.name for f in m.frames]
        assert nm.same_as(m)
    # the two models differ (the plant carries the tool): the check is not trivially true
    assert not arm["plant"].same_as(s.known.model)


def test_tip_state_and_aba_equal_python(arm):
    s, pm = arm["setup"], arm["plant"]
    model, data, tip = s.plant.model, s.plant.model.createData(), s.plant.flange_id
    for q, v, tau, _ in _states(s.plant):
        p, pv = pm.tip_state(q, v, tip)
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacement(model, data, tip)
        _close(p, data.oMf[tip].translation, "tip position")
        _close(pv, pin.getFrameVelocity(model, data, tip, LWA).linear, "tip velocity")
        _close(pm.aba(q, v, tau), pin.aba(model, data, q, v, tau), "aba")


def test_jacobian_and_regressor_equal_python(arm):
    s, km = arm["setup"], arm["known"]
    model, data, fl = s.known.model, s.known.model.createData(), s.known.flange_id
    for q, v, _, a in _states(s.known):
        J, H = km.frame_jacobian(q, fl)
        _close(J, pin.computeFrameJacobian(model, data, q, fl, LWA), "frame Jacobian")
        _close(H, data.oMf[fl].homogeneous, "flange pose")
        Y = km.regressor(q, v, a)
        Ypy = pin.computeJointTorqueRegressor(model, data, q, v, a)
        assert Y.shape == Ypy.shape == (model.nv, 10 * (model.njoints - 1))
        _close(Y, Ypy, "joint torque regressor")
        # and the regressor is the dynamics: Y theta = rnea (an independent check of the layout)
        _close(Y @ s.known.dynamic_parameters(), pin.rnea(model, data, q, v, a), "Y theta = rnea")


def test_njit_calls_tip_state_and_aba_in_nopython_mode(arm):
    s, pm = arm["setup"], arm["plant"]
    f = native.njit_tip_and_aba()
    model, data, tip = s.plant.model, s.plant.model.createData(), s.plant.flange_id
    p, pv, a = np.empty(3), np.empty(3), np.empty(s.plant.nv)
    for q, v, tau, _ in _states(s.plant, seed=2):
        assert f(pm.handle, q, v, tip, tau, p, pv, a) == 0
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacement(model, data, tip)
        _close(p, data.oMf[tip].translation, "njit tip position")
        _close(pv, pin.getFrameVelocity(model, data, tip, LWA).linear, "njit tip velocity")
        _close(a, pin.aba(model, data, q, v, tau), "njit aba")
    assert len(f.nopython_signatures) >= 1  # compiled in nopython mode (no object-mode fallback)


def test_floor_block_times_and_rejects_bad_frames(arm):
    s, pm, km = arm["setup"], arm["plant"], arm["known"]
    q, v, tau, a = next(_states(s.known))
    out = native.floor_block(pm, km, s.plant.flange_id, s.known.flange_id, q, v, tau, a, 20)
    assert out.shape == (20,) and np.all(out > 0)
    with pytest.raises(ValueError, match="frame id"):
        native.floor_block(pm, km, pm.nframes, s.known.flange_id, q, v, tau, a, 1)
    with pytest.raises(ValueError, match=r"q must have shape"):
        pm.aba(np.zeros(pm.nq + 1), v, tau)


def test_bogus_compiler_warns_once_and_returns_none(monkeypatch, tmp_path):
    monkeypatch.setattr(nbuild, "_warned", False)
    monkeypatch.setattr(nbuild, "cache_root", lambda: tmp_path)
    with pytest.warns(nbuild.NativeUnavailable, match=r"no working C\+\+ compiler '/nonexistent/g\+\+'"):
        assert nbuild.build(compiler="/nonexistent/g++") is None
    with warnings.catch_warnings(record=True) as w:  # one warning per process, not one per try
        warnings.simplefilter("always")
        assert nbuild.build(compiler="/nonexistent/g++") is None
    assert not [x for x in w if issubclass(x.category, nbuild.NativeUnavailable)]


def test_without_a_compiler_a_library_built_before_for_this_source_serves(monkeypatch, tmp_path):
    """Finding 6 of issue #19's newcomer: the cache key holds the compiler's version, so with no compiler a built
    library was ignored. Now its source-key (source, pin version, wheel folder) is matched: the same source serves,
    with no warning; another source's library does not, and the one warning says why."""
    prefix = nbuild.pin_prefix()
    monkeypatch.setattr(nbuild, "cache_root", lambda: tmp_path)
    monkeypatch.setattr(nbuild, "_warned", False)
    other = tmp_path / "other"
    other.mkdir()
    (other / nbuild.LIB_NAME).write_bytes(b"x")
    (other / nbuild.SOURCE_KEY_FILE).write_text("0123456789abcdef\n")
    with pytest.warns(nbuild.NativeUnavailable, match="no library built before"):
        assert nbuild.build(compiler="/nonexistent/g++") is None
    assert nbuild.cached_library(compiler="/nonexistent/g++") is None
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / nbuild.LIB_NAME).write_bytes(b"x")
    (mine / nbuild.SOURCE_KEY_FILE).write_text(nbuild.source_key(prefix) + "\n")
    monkeypatch.setattr(nbuild, "_warned", False)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert nbuild.build(compiler="/nonexistent/g++") == mine / nbuild.LIB_NAME
        assert nbuild.cached_library(compiler="/nonexistent/g++") == mine / nbuild.LIB_NAME
    assert not [x for x in w if issubclass(x.category, nbuild.NativeUnavailable)]


def test_a_build_writes_its_source_key():
    """What :func:`prebuilt` matches is written beside the library built (the venv's cache, built by the scripts)."""
    path = nbuild.build()
    if path is None:
        pytest.skip("no compiler on this machine")
    assert (path.parent / nbuild.SOURCE_KEY_FILE).read_text().strip() == nbuild.source_key(nbuild.pin_prefix())
    assert nbuild.prebuilt(nbuild.pin_prefix()) == path


def test_failing_compile_warns_and_returns_none(monkeypatch, tmp_path):
    fake = tmp_path / "fake-cxx"
    fake.write_text('#!/bin/sh\nif [ "$1" = "--version" ]; then echo "fake-cxx 1.0"; exit 0; fi\n'
                    'echo "fake-cxx: error: cannot compile" >&2; exit 3\n')
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setattr(nbuild, "_warned", False)
    monkeypatch.setattr(nbuild, "cache_root", lambda: tmp_path / "cache")
    with pytest.warns(nbuild.NativeUnavailable, match=r"exited with 3: fake-cxx: error: cannot compile"):
        assert nbuild.build(compiler=str(fake)) is None
    assert not any(p.suffix == ".so" for p in (tmp_path / "cache").rglob("*"))  # no half-written library left
    assert os.path.isdir(tmp_path / "cache")


def test_the_algorithms_are_the_wheels_own_instantiations():
    """ABA, the frame Jacobian and the regressor are called with the argument types of
    libpinocchio_default's explicit instantiations, so the library links to the wheel's code
    (undefined 'U' symbols) instead of compiling its own copy ('W'): docs/quirks.md."""
    import shutil
    import subprocess

    _lib_or_skip()
    if shutil.which("nm") is None:
        pytest.skip("nm (binutils) is not installed")
    out = subprocess.run(["nm", "-DC", str(native.library_path())], capture_output=True, text=True,
                         check=True).stdout
    for name in ("pinocchio::aba<", "pinocchio::computeFrameJacobian<", "pinocchio::computeJointTorqueRegressor<",
                 "pinocchio::impl::forwardKinematics<"):
        kinds = {(line.split()[0] if len(line.split()[0]) == 1 else line.split()[1])
                 for line in out.splitlines() if name in line}
        assert kinds == {"U"}, (name, kinds)


def test_the_build_command_exits_0_with_one_warning_when_it_cannot_build(tmp_path):
    """scripts/_env.sh runs `python -m rfc.native.build`: without a compiler it must not fail
    the install, and it says once why rfc keeps its Python path."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "CXX": "/nonexistent/c++", "RFC_NATIVE_CACHE": str(tmp_path / "c")}
    r = subprocess.run([sys.executable, "-m", "rfc.native.build"], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("NativeUnavailable") == 1, r.stderr
    assert "no working C++ compiler '/nonexistent/c++'" in r.stderr
    r2 = subprocess.run([sys.executable, "-m", "rfc.native.build"], capture_output=True, text=True,
                        env={**env, "RFC_NATIVE_CACHE": str(nbuild.build().parent.parent)}, cwd=tmp_path, timeout=300)
    assert r2.returncode == 0 and "NativeUnavailable" not in r2.stderr, r2.stderr  # a library built before serves
    assert "native library up to date" in r2.stdout, r2.stdout
    assert "rfc uses its Python path" in r.stdout + r.stderr
    assert "build_library()" not in r.stderr and "warn_once" not in r.stderr, r.stderr  # the message, no rfc source line
