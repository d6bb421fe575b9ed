"""Trajectories as objects (issue #15, item 2): every kind, the kernel's table, Python trajectories.

Each kind's compiled table is checked against its formula written out here (not the class's own
methods); the logged x_d of a run against the object's own values, to the reported fit error; a
plain Python callable runs through the API; bad trajectories are refused by name.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rfc import config
from rfc.errors import ConfigError
from rfc.experiments import paper_config, simulate, with_changes
from rfc.trajectory import (CircleTrajectory, LemniscateTrajectory, LissajousTrajectory, SetpointTrajectory,
                            TableTrajectory, WaypointTrajectory, compile_trajectory, from_config)

XC = (3.12, 1.57)
RNG = np.random.default_rng(7)


def table(ct, s):
    """x_v (n, 2) and dx_v/ds (n, 2) of the compiled table at the times s."""
    out = np.empty(4)
    vals = []
    for x in np.atleast_1d(s):
        ct.evaluate(float(x), out)
        vals.append(out.copy())
    v = np.array(vals)
    return v[:, :2], v[:, 2:]


def test_circle_table_is_the_circle():
    ct = compile_trajectory(CircleTrajectory(XC, 0.7, 0.4, 0.3))
    s = RNG.uniform(0, 100, 400)  # beyond one period: it wraps
    a = 0.4 * s + 0.3
    x, d = table(ct, s)
    np.testing.assert_allclose(x, 0.7 * np.c_[np.cos(a), np.sin(a)], atol=1e-12)
    np.testing.assert_allclose(d, 0.28 * np.c_[-np.sin(a), np.cos(a)], atol=1e-11)
    assert ct.periodic and ct.period == pytest.approx(2 * math.pi / 0.4)
    assert ct.extent == pytest.approx(0.7) and ct.peak_speed == pytest.approx(0.28)
    assert ct.fit_error < 1e-12 and ct.fit_error_rate < 1e-10


def test_lemniscate_table_is_bernoullis_lemniscate():
    ct = compile_trajectory(LemniscateTrajectory(XC, 0.8, -0.3))
    s = RNG.uniform(0, 60, 300)
    a = -0.3 * s
    den = 1 + np.sin(a) ** 2
    x, d = table(ct, s)
    np.testing.assert_allclose(x, 0.8 * np.c_[np.cos(a) / den, np.sin(a) * np.cos(a) / den], atol=1e-12)
    # the derivative against a central difference of the formula
    h = 1e-6

    def f(t):
        b = -0.3 * t
        return 0.8 * np.c_[np.cos(b), np.sin(b) * np.cos(b)] / (1 + np.sin(b) ** 2)[:, None]

    np.testing.assert_allclose(d, (f(s + h) - f(s - h)) / (2 * h), atol=1e-8)
    # (x²+y²)² = a²(x²−y²): on Bernoulli's lemniscate
    r2 = (x ** 2).sum(axis=1)
    np.testing.assert_allclose(r2 ** 2, 0.64 * (x[:, 0] ** 2 - x[:, 1] ** 2), atol=1e-11)


def test_lissajous_table_is_the_figure():
    ct = compile_trajectory(LissajousTrajectory(XC, (0.6, 0.5), (1, 2), 0.2, 0.5))
    s = RNG.uniform(0, 80, 300)
    x, d = table(ct, s)
    np.testing.assert_allclose(x, np.c_[0.6 * np.sin(0.2 * s + 0.5), 0.5 * np.sin(0.4 * s)], atol=1e-12)
    np.testing.assert_allclose(d, np.c_[0.12 * np.cos(0.2 * s + 0.5), 0.2 * np.cos(0.4 * s)], atol=1e-11)
    assert ct.period == pytest.approx(2 * math.pi / 0.2)


def test_setpoint_is_at_rest():
    ct = compile_trajectory(SetpointTrajectory(XC))
    x, d = table(ct, [0.0, 3.0, 1e4])
    assert np.all(x == 0.0) and np.all(d == 0.0) and not ct.periodic and ct.period == 5.0
    np.testing.assert_allclose(ct.sample([7.0]), [XC])


def test_waypoints_pass_their_points_at_rest_at_the_ends_and_hold_the_last():
    pts = [[3.12, 1.57], [3.7, 1.6], [3.6, 2.2], [2.6, 2.0], [3.0, 1.2]]
    times = [0.0, 4.0, 9.0, 15.0, 20.0]
    obj = WaypointTrajectory(pts, times)
    ct = compile_trajectory(obj)
    x, d = table(ct, times)
    np.testing.assert_allclose(x + np.asarray(XC), pts, atol=1e-12)  # x_c = the first point
    assert np.abs(d[0]).max() < 1e-12 and np.abs(d[-1]).max() < 1e-12  # at rest at both ends
    # zero acceleration at the ends: the velocity a little inside grows like the third power of the time
    _, d1 = table(ct, [1e-3, 20.0 - 1e-3])
    assert np.abs(d1).max() < 1e-6
    # C²: the object's second derivative is continuous across every inner waypoint
    for t in times[1:-1]:
        np.testing.assert_allclose(obj.ddx_v(t - 1e-9), obj.ddx_v(t + 1e-9), atol=1e-6)
        np.testing.assert_allclose(obj.dx_v(t - 1e-9), obj.dx_v(t + 1e-9), atol=1e-8)
    xh, dh = table(ct, [25.0, 500.0])  # after the end: the last point, at rest
    np.testing.assert_allclose(xh + np.asarray(XC), [pts[-1], pts[-1]], atol=1e-12)
    assert np.all(dh == 0.0)
    assert ct.duration == 20.0 and ct.period == 20.0


def test_table_csv_is_interpolated_and_wraps_or_holds(tmp_path):
    t = np.linspace(0, 12, 25)
    u = 2 * np.pi * t / 12
    xy = np.c_[3.0 + 0.5 * np.cos(u), 1.5 + 0.3 * np.sin(2 * u)]
    xy[-1] = xy[0]
    f = tmp_path / "path.csv"
    f.write_text("t,x_h,x_v\n" + "\n".join(f"{a},{b},{c}" for a, (b, c) in zip(t, xy)))
    per = compile_trajectory(TableTrajectory.from_csv(f, centre=(3.0, 1.5), periodic=True))
    x, _ = table(per, t)
    np.testing.assert_allclose(x + [3.0, 1.5], xy, atol=1e-12)  # through every row
    s = RNG.uniform(0, 12, 50)
    np.testing.assert_allclose(table(per, s + 12.0)[0], table(per, s)[0], atol=1e-12)  # it wraps
    # between the rows: close to the curve it samples (a cubic spline of 24 intervals)
    ui = 2 * np.pi * s / 12
    np.testing.assert_allclose(table(per, s)[0], np.c_[0.5 * np.cos(ui), 0.3 * np.sin(2 * ui)], atol=2e-3)
    fin = compile_trajectory(TableTrajectory.from_csv(f))
    xe, de = table(fin, [12.0, 30.0])
    np.testing.assert_allclose(xe + fin.centre, [xy[-1], xy[-1]], atol=1e-12)
    assert np.all(de[1] == 0.0) and np.abs(de[0]).max() < 1e-9  # clamped: at rest at its end, then held


def test_config_kinds_and_the_table_file_beside_the_config(tmp_path):
    (tmp_path / "p.csv").write_text("# t, x_h, x_v\n0,3.0,1.5\n5,3.4,1.6\n10,3.0,1.5\n")
    text = _paper_with('[trajectory]\nkind = "table"\nfile = "p.csv"\nperiodic = true\n')
    cfgp = tmp_path / "t.toml"
    cfgp.write_text(text)
    cfg = config.load(cfgp)
    obj = from_config(cfg["trajectory"], cfg["_source"])
    assert isinstance(obj, TableTrajectory) and obj.period == 10.0 and obj.centre == (3.0, 1.5)


def _paper_with(section: str) -> str:
    import re
    from rfc.experiments import PAPER_TOML

    text = PAPER_TOML.read_text()
    return re.sub(r"\n\[trajectory\]\n(?:(?!\n\[).)*", "\n" + section, text, count=1, flags=re.S)


@pytest.mark.parametrize("section,key,words", [
    ('[trajectory]\nkind = "spiral"\ncentre = [3, 1.5]\n', "trajectory.kind", "lissajous"),
    ('[trajectory]\nkind = "lissajous"\ncentre = [3, 1.5]\nomega = 0.2\nfrequencies = [1, 2]\n',
     "trajectory.amplitude", "required by kind 'lissajous'"),
    ('[trajectory]\ncentre = [3, 1.5]\nradius = 0.5\nomega = 0.4\npoints = [[1, 2], [2, 3]]\n',
     "trajectory.points", "not used"),
    ('[trajectory]\nkind = "lissajous"\ncentre = [3, 1.5]\nomega = 0.2\namplitude = [0.5, 0.5]\n'
     'frequencies = [1, 2.5]\n', "trajectory.frequencies", "integers"),
    ('[trajectory]\nkind = "waypoints"\npoints = [[3, 1.5], [3.2, 1.5]]\ntimes = [0, 5, 9]\n',
     "trajectory.times", "one time per point"),
    ('[trajectory]\nkind = "waypoints"\npoints = [[3, 1.5], [3.2, 1.5]]\ntimes = [1, 5]\n',
     "trajectory.times", "the first 0"),
])
def test_bad_trajectory_config_is_refused_by_name(section, key, words):
    with pytest.raises(ConfigError) as e:
        config.loads(_paper_with(section))
    assert e.value.key == key and words in str(e.value)


def test_bad_table_files_are_refused_by_name(tmp_path):
    with pytest.raises(ConfigError, match="trajectory.file") as e:
        TableTrajectory.from_csv(tmp_path / "missing.csv")
    assert "readable" in str(e.value)
    bad = tmp_path / "bad.csv"
    bad.write_text("0,1,2\n2,1,2\n1,1,2\n")
    with pytest.raises(ConfigError, match="increasing"):
        TableTrajectory.from_csv(bad)
    bad.write_text("0,1,2\n2,1,2\n4,1.5,2\n")
    with pytest.raises(ConfigError) as e:
        TableTrajectory.from_csv(bad, periodic=True)
    assert e.value.key == "trajectory.periodic" and "repeats the first" in str(e.value)


def _raises(s):
    raise RuntimeError("no data here")


class _Nan:
    centre = XC
    period = 10.0

    def x_v(self, s):
        return [np.nan, 0.0] if s > 3 else [0.0, 0.0]


class _BadPeriod:
    centre = XC
    period = -2.0

    def x_v(self, s):
        return [0.0, 0.0]


class _NotClosed:
    centre = XC
    period = 10.0

    def x_v(self, s):
        return [0.1 * s, 0.0]


class _FasterCircle(CircleTrajectory):
    """A subclass that overrides x_v (scalar code) but not dx_v: its derivative is not its path's."""

    def x_v(self, s):
        a = 2 * self.omega * s
        return [self.radius * math.cos(a), self.radius * math.sin(a)]


class _WrongAcceleration(CircleTrajectory):
    """x_v and dx_v consistent, ddx_v off by a factor 2."""

    def ddx_v(self, s):
        return 2.0 * CircleTrajectory.ddx_v(self, s)


@pytest.mark.parametrize("obj,key,words", [
    (_raises, "trajectory", "raised RuntimeError: no data here"),
    (lambda s: [1.0, 2.0, 3.0], "trajectory", "returns 2 numbers"),
    (lambda s: "ab", "trajectory", "returns 2 numbers"),
    (_Nan(), "trajectory", "finite"),
    (_BadPeriod(), "trajectory.period", "> 0"),
    (_NotClosed(), "trajectory.period", "differs from x_v(0)"),
    (42, "trajectory", "x_v(s)"),
    (_FasterCircle(XC, 0.5, 0.4), "trajectory", "is the derivative of its x_v"),
    (_WrongAcceleration(XC, 0.5, 0.4), "trajectory", "ddx_v(s) is the derivative of its dx_v"),
])
def test_python_trajectories_the_kernel_cannot_use_are_refused(obj, key, words):
    with pytest.raises(ConfigError) as e:
        compile_trajectory(obj, run_s=20.0, centre=XC)
    assert e.value.key == key and words in str(e.value)


def test_a_subclass_of_circle_is_its_own_trajectory():
    """Issue #15: a subclass of CircleTrajectory was silently ignored (the kernel wrote the circle itself)."""

    class Slower(CircleTrajectory):
        ddx_v = None  # not given (the circle's would be wrong): from a spline of dx_v

        @property
        def period(self):
            return 4 * math.pi / abs(self.omega)

        def x_v(self, s):  # scalar code, a circle at half the rate
            a = 0.5 * self.omega * s
            return [self.radius * math.cos(a), self.radius * math.sin(a)]

        def dx_v(self, s):
            a = 0.5 * self.omega * s
            return [-0.5 * self.omega * self.radius * math.sin(a), 0.5 * self.omega * self.radius * math.cos(a)]

    ct = compile_trajectory(Slower(XC, 0.5, 0.4, 0.0))
    assert ct.kind == "python: Slower" and ct.span == pytest.approx(4 * math.pi / 0.4)
    s = np.array([1.0, 7.0])
    x, _ = table(ct, s)
    np.testing.assert_allclose(x, 0.5 * np.c_[np.cos(0.2 * s), np.sin(0.2 * s)], atol=1e-10)


def test_a_plain_callable_needs_a_centre():
    with pytest.raises(ConfigError) as e:
        compile_trajectory(lambda s: [0.0, 0.0], run_s=10.0)
    assert e.value.key == "trajectory.centre"


@pytest.fixture(scope="module")
def lissajous_run():
    cfg = with_changes(paper_config(), {"trajectory": {"kind": "lissajous", "radius": None, "amplitude": [0.5, 0.4],
                                                       "frequencies": [1, 2], "omega": 0.5}})
    return simulate(cfg, duration=15.0, quiet=True)


def test_logged_x_d_is_the_objects_own_to_the_fit_error(lissajous_run):
    result, summary = lissajous_run
    s = result.setup
    log = result.log
    Tc = s.cfg["cartesian"]["fade_s"]
    tau = np.maximum(0.0, log["clock"] - Tc)
    xv = np.c_[0.5 * np.sin(0.5 * tau), 0.4 * np.sin(1.0 * tau)]  # the object's formula, written out
    expect = np.asarray(s.trajectory.centre) + log["w"][:, None] * xv
    fit = summary["trajectory"]["fit_error"]
    assert summary["trajectory"]["kind"] == "lissajous" and fit < 1e-9
    assert np.abs(log["x_d"] - expect).max() <= fit + 1e-12
    assert log["w"].max() == 1.0 and tau.max() > 5.0  # the figure was under way, at its full size


def test_a_python_callable_tracks_through_the_api():
    def xv(s):  # a plain callable: an ellipse, no attributes (open-ended, its centre from the config)
        return [0.5 * math.cos(0.6 * s), 0.3 * math.sin(0.6 * s)]

    result, summary = simulate(paper_config(), duration=15.0, quiet=True, trajectory=xv)
    log = result.log
    tau = np.maximum(0.0, log["clock"] - result.setup.cfg["cartesian"]["fade_s"])
    expect = np.asarray([3.12, 1.57]) + log["w"][:, None] * np.c_[0.5 * np.cos(0.6 * tau), 0.3 * np.sin(0.6 * tau)]
    tr = summary["trajectory"]
    assert tr["kind"] == "python: test_a_python_callable_tracks_through_the_api.<locals>.xv" and tr["open_ended"]
    assert np.abs(log["x_d"] - expect).max() <= tr["fit_error"] + 1e-12
    assert summary["outcome"] == "tracked", summary.get("outcome_reason")
    assert summary["rms_error_last_period"] < 0.01


def test_a_table_with_corners_compiles_and_passes_through_its_rows():
    """A newcomer's CSV, a rounded square (straight sides, quarter-circle corners, a row every 0.25 s),
    was refused by rfc's check of its own spline ("ddx_v is not the derivative of dx_v"): the third
    derivative jumps where a side meets a corner, and the spline through ẋ_v overshoots there. rfc's own
    kinds are consistent by construction; the table now compiles and passes through every row."""
    from rfc.trajectory import TableTrajectory, compile_trajectory, table_eval

    side, r, speed = 0.6, 0.15, 0.1  # V, V, V/s: a square of side 0.6 V with corners of radius 0.15 V
    pts = []
    half = side / 2 - r
    for k, (cx, cy) in enumerate([(half, half), (-half, half), (-half, -half), (half, -half)]):
        a0 = k * np.pi / 2
        for a in np.linspace(a0, a0 + np.pi / 2, 5)[:-1]:  # the corner's arc
            pts.append((cx + r * np.cos(a), cy + r * np.sin(a)))
        nx, ny = [(-half, half), (-half, -half), (half, -half), (half, half)][k]
        e = np.array((nx + r * np.cos(a0 + np.pi / 2), ny + r * np.sin(a0 + np.pi / 2)))
        b = np.array((cx + r * np.cos(a0 + np.pi / 2), cy + r * np.sin(a0 + np.pi / 2)))
        for u in np.linspace(0, 1, 7)[:-1]:  # the straight side to the next corner
            pts.append(tuple(b + u * (e - b)))
    pts.append(pts[0])
    xy = np.array(pts) + np.array([3.12, 1.57])
    t = np.arange(len(xy)) * 0.25
    tr = compile_trajectory(TableTrajectory(t, xy, centre=(3.12, 1.57), periodic=True))
    out = np.empty(4)
    for ti, p in zip(t[:-1], xy[:-1]):
        table_eval(tr.table, 0, float(ti), out)
        assert out[:2] + np.array([3.12, 1.57]) == pytest.approx(p, abs=1e-9 + 2 * tr.fit_error)
    assert tr.fit_error < 1e-6


class _ThreePoints:
    """Three feature points: a rotating triangle about x_c (width 6), its derivative given."""

    width = 6
    period = 2.0
    centre = (0.1, -0.2, 0.5, -0.2, 0.1, 0.3)
    r = np.array([[0.0, 0.0], [0.4, 0.0], [0.0, 0.5]])

    def _rot(self, s):
        a = 2.0 * math.pi * s / self.period
        return np.array([[math.cos(a) - 1.0, -math.sin(a)], [math.sin(a), math.cos(a) - 1.0]]), a

    def x_v(self, s):
        R, _ = self._rot(s)
        return (self.r @ R.T).reshape(-1)  # each point's displacement from its place at s = 0

    def dx_v(self, s):
        _, a = self._rot(s)
        w = 2.0 * math.pi / self.period
        dR = w * np.array([[-math.sin(a), -math.cos(a)], [math.cos(a), -math.sin(a)]])
        return (self.r @ dR.T).reshape(-1)


def test_a_table_of_several_feature_points_is_each_points_path():
    """Issue #18's tables: width 2m, one quintic per coordinate; the kernel's evaluation against the formula."""
    from rfc.trajectory import compile_trajectory, table_eval

    obj = _ThreePoints()
    ct = compile_trajectory(obj)
    assert ct.width == 6 and ct.points == 3 and len(ct.centre) == 6
    out = np.empty(12)
    for s in np.linspace(0.0, 5.0, 37):  # past the period: it wraps
        table_eval(ct.table, 0, float(s), out)
        np.testing.assert_allclose(out[:6], obj.x_v(s), atol=1e-7)
        np.testing.assert_allclose(out[6:], obj.dx_v(s), atol=1e-5)
    assert ct.fit_error < 1e-7 and ct.fit_error_rate < 1e-5
    # extent: the largest displacement of any one point (2 sin(π/2)·|r| at half a period), not of the stack
    assert ct.extent == pytest.approx(2 * 0.5, rel=1e-3)
    xd = ct.sample([0.0, 0.5])
    assert xd.shape == (2, 6)
    np.testing.assert_allclose(xd[1], np.asarray(obj.centre) + obj.x_v(0.5), atol=1e-7)
    # a point count the object does not deliver is refused by name
    bad = _ThreePoints()
    bad.width = 4
    with pytest.raises(ConfigError, match=r"trajectory.centre.*4 finite numbers \(x_c of 2 feature points"):
        compile_trajectory(bad)
    bad.centre = obj.centre[:4]
    with pytest.raises(ConfigError, match="returns 4 numbers"):
        compile_trajectory(bad)
    bad.width = 3
    with pytest.raises(ConfigError, match="trajectory.width"):
        compile_trajectory(bad)


def test_a_csv_header_names_the_columns_in_any_order_or_is_refused(tmp_path):
    """Newcomer #15 (F5): a header was skipped unread, so ``t,x_v,x_h`` silently swapped the two image columns.
    Now a header is read by name (t, x_h, x_v in any order), and one that does not name all three is refused."""
    from rfc.trajectory import TableTrajectory

    rows = [(0.0, 3.0, 1.0), (1.0, 3.2, 1.1), (2.0, 3.1, 1.4), (3.0, 2.9, 1.2)]
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join(f"{t},{h},{v}" for t, h, v in rows))
    swapped = tmp_path / "swapped.csv"
    swapped.write_text("t, x_v, x_h\n" + "\n".join(f"{t},{v},{h}" for t, h, v in rows))
    named = tmp_path / "named.csv"
    named.write_text("Time,U,V\n" + "\n".join(f"{t},{h},{v}" for t, h, v in rows))
    ref = TableTrajectory.from_csv(plain)
    s = np.linspace(0.0, 3.0, 31)
    for f in (swapped, named):
        tr = TableTrajectory.from_csv(f)
        np.testing.assert_array_equal(tr.xy, ref.xy)
        np.testing.assert_array_equal(tr.x_v(s), ref.x_v(s))
    for header in ("time,foo,bar", "t,x_h,x_h", "t,x_h", "t,x_h,x_v,z"):
        bad = tmp_path / "bad.csv"
        bad.write_text(header + "\n" + "\n".join(f"{t},{h},{v}" for t, h, v in rows))
        with pytest.raises(ConfigError, match=r"trajectory\.file.*a header row naming the 3 columns t, x_h, x_v"):
            TableTrajectory.from_csv(bad)


def test_times_out_of_order_name_where(tmp_path):
    """Newcomer #15 (F6): the out-of-order errors say which row or index."""
    from rfc.trajectory import TableTrajectory, WaypointTrajectory

    f = tmp_path / "t.csv"
    f.write_text("0,3,1\n1,3.1,1\n0.5,3.2,1\n2,3,1\n")
    with pytest.raises(ConfigError, match=r"data row 3: t = 0\.5 after t = 1\)"):
        TableTrajectory.from_csv(f)
    with pytest.raises(ConfigError, match=r"times\[2\] = 1 after times\[1\] = 2\)"):
        WaypointTrajectory([[3, 1], [3.1, 1], [3.2, 1.1]], [0, 2, 1])
