"""Joint draws of a list-valued key about its nominal (rfc.sweep, ``about_nominal``; issue #18's markers sweep): the
draws stay in the stated ranges, use only the nominal markers and the true tip, are reproducible from the seed, and a
bad spec is refused naming the key, the value and the allowed range. Nothing is simulated here."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rfc import sweep
from rfc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXP = ROOT / "rfc" / "experiments"
DRAW = ('"tool.true_markers" = { about_nominal = { scale = [0.7, 1.3], rotate_deg = [-20.0, 20.0], axis = "flange_z", '
        'pivot = "tip" } }')


def _spec(tmp_path, body: str, draws: int = 40, seed: int = 18, name: str = "m.toml", extra: str = ""):
    p = tmp_path / name
    p.write_text(f'base = "{EXP / "ur5_markers.toml"}"\nseed = {seed}\ndraws = {draws}\n{extra}\n[distributions]\n'
                 f'{body}\n')
    return sweep.load_spec(p)


def _unrotate(deg, axis_index, v):
    """R(−deg) v about the flange axis ``axis_index`` (written here, independently of rfc.sweep._rotation)."""
    c, s = math.cos(math.radians(-deg)), math.sin(math.radians(-deg))
    i, j = (axis_index + 1) % 3, (axis_index + 2) % 3
    out = np.array(v, float)
    out[i], out[j] = c * v[i] - s * v[j], s * v[i] + c * v[j]
    return out


def test_about_nominal_draws_stay_in_the_stated_ranges_about_the_nominal(tmp_path):
    spec = _spec(tmp_path, DRAW, draws=40)
    runs = sweep.plan(spec)
    nominal = np.array(spec.base["tool"]["nominal_markers"])
    tip = np.array(spec.base["tool"]["true_offset"])
    angles = []
    for r in runs:
        M = np.array(r.values["tool.true_markers"])
        assert M.shape == nominal.shape
        assert r.config["tool"]["true_markers"] == r.values["tool.true_markers"]  # the run's config holds the draw
        assert np.array_equal(M[0], tip)  # marker 1 is the true tip, exactly (config.check_markers asks it)
        deg = r.values["tool.true_markers:rotate_deg"]
        assert -20.0 <= deg <= 20.0
        angles.append(deg)
        for a in (1, 2):
            d_nom = nominal[a] - nominal[0]
            s = _unrotate(deg, 2, M[a] - tip) / d_nom  # every nominal coordinate here is non-zero
            assert np.all(s >= 0.7 - 1e-12) and np.all(s <= 1.3 + 1e-12), (r.index, a, s)
            assert np.allclose(s, r.values["tool.true_markers:scale"][a - 1], rtol=0, atol=1e-12)
            # the turn is about the flange z through the tip: the z offset is the scaled nominal z alone
            assert M[a][2] - tip[2] == pytest.approx(s[2] * d_nom[2], abs=1e-15)
    # the draws cover the ranges (40 draws of U[-20, 20]: the spread is not a constant)
    assert max(angles) > 10.0 and min(angles) < -10.0
    scales = np.array([r.values["tool.true_markers:scale"] for r in runs])
    assert scales.min() < 0.75 and scales.max() > 1.25


def test_about_nominal_is_reproducible_from_the_seed_and_changes_with_it(tmp_path):
    a = sweep.plan(_spec(tmp_path, DRAW, draws=5, name="a.toml"))
    b = sweep.plan(_spec(tmp_path, DRAW, draws=5, name="b.toml"))
    c = sweep.plan(_spec(tmp_path, DRAW, draws=5, seed=19, name="c.toml"))
    assert [r.values["tool.true_markers"] for r in a] == [r.values["tool.true_markers"] for r in b]
    assert [r.key for r in a] == [r.key for r in b]
    assert [r.values["tool.true_markers"] for r in a] != [r.values["tool.true_markers"] for r in c]
    # draw d is numpy default_rng([seed, d]): 3 scales per marker after the first, then the angle
    rng = np.random.default_rng([18, 3])
    s = rng.uniform(0.7, 1.3, size=(2, 3))
    deg = rng.uniform(-20.0, 20.0)
    assert a[3].values["tool.true_markers:rotate_deg"] == deg
    assert np.array_equal(np.array(a[3].values["tool.true_markers:scale"]), s)


def test_the_draw_uses_the_run_s_nominal_and_tip_not_the_base_s_true_markers(tmp_path):
    """The base's true markers play no part: a base with other true markers gives the same draw, and the draw
    follows an overridden true tip (marker 1) and an overridden nominal."""
    a = sweep.plan(_spec(tmp_path, DRAW, draws=3, name="a.toml"))
    other = _spec(tmp_path, DRAW, draws=3, name="b.toml",
                  extra='[overrides]\n"tool.true_offset" = [0.02, 0.01, 0.11]\n')
    b = sweep.plan(other)
    for ra, rb in zip(a, b):
        Ma, Mb = np.array(ra.values["tool.true_markers"]), np.array(rb.values["tool.true_markers"])
        assert np.array_equal(Mb[0], [0.02, 0.01, 0.11])
        assert np.allclose(Mb - Mb[0], Ma - Ma[0], atol=1e-15)  # the same offsets from the tip
    c = sweep.plan(_spec(tmp_path, DRAW, draws=3, name="c.toml", extra='[overrides]\n"tool.true_markers" = '
                         '[[0.01, 0.0, 0.1], [0.5, 0.5, 0.5], [-0.5, 0.2, 0.1]]\n'))
    assert [r.values["tool.true_markers"] for r in c] == [r.values["tool.true_markers"] for r in a]
    zero = sweep.plan(_spec(tmp_path, '"tool.true_markers" = { about_nominal = { scale = [1.0, 1.0] } }', draws=2,
                            name="z.toml"))
    nominal = np.array(zero[0].config["tool"]["nominal_markers"])
    tip = np.array(zero[0].config["tool"]["true_offset"])
    for r in zero:  # no scale, no turn: the nominal pattern moved onto the true tip
        assert np.allclose(np.array(r.values["tool.true_markers"]), nominal - nominal[0] + tip, atol=1e-15)


def test_the_shipped_markers_sweep_draws_its_tools_about_the_nominal():
    spec = sweep.load_spec(EXP / "ur5_markers_robustness.toml")
    d = spec.distributions["tool.true_markers"]
    assert d == {"about_nominal": {"scale": [0.7, 1.3], "rotate_deg": [-20.0, 20.0], "axis": "flange_z", "pivot": "tip"}}
    assert "choice" not in (EXP / "ur5_markers_robustness.toml").read_text()
    # the design's declared marker bounds are the drawn ranges (the pre-flight's "reach (pattern)" checks them)
    assert spec.overrides["uncertainty.marker_scale"] == d["about_nominal"]["scale"]
    assert spec.overrides["uncertainty.marker_rotate_deg"] == d["about_nominal"]["rotate_deg"]
    runs = sweep.plan(spec)
    assert len(runs) == 100 and len({r.key for r in runs}) == 100
    # the figures plot success against the draw's angle (a number), not the list of markers
    assert "tool.true_markers:rotate_deg" in spec.swept and "tool.true_markers" not in spec.swept


@pytest.mark.parametrize("body, key, words", [
    ('"tool.true_markers" = { about_nominal = { scale = [0.0, 1.3] } }', "distributions.tool.true_markers.about_nominal.scale",
     "0 < low <= high"),
    ('"tool.true_markers" = { about_nominal = { scale = [1.3, 0.7] } }', "distributions.tool.true_markers.about_nominal.scale",
     "0 < low <= high"),
    ('"tool.true_markers" = { about_nominal = { rotate_deg = [-200.0, 20.0] } }',
     "distributions.tool.true_markers.about_nominal.rotate_deg", "-180 <= low <= high <= 180"),
    ('"tool.true_markers" = { about_nominal = { scale = [0.7, 1.3], axis = "z" } }',
     "distributions.tool.true_markers.about_nominal.axis", "flange_x, flange_y, flange_z"),
    ('"tool.true_markers" = { about_nominal = { scale = [0.7, 1.3], pivot = "centroid" } }',
     "distributions.tool.true_markers.about_nominal.pivot", "tip"),
    ('"tool.true_markers" = { about_nominal = { scale = [0.7, 1.3], spin = 1 } }',
     "distributions.tool.true_markers.about_nominal", "scale, rotate_deg, axis, pivot"),
    ('"tool.true_markers" = { about_nominal = {} }', "distributions.tool.true_markers.about_nominal", "scale = [low"),
    ('"tool.true_offset" = { about_nominal = { scale = [0.7, 1.3] } }', "distributions.tool.true_offset",
     "tool.true_markers (about tool.nominal_markers)"),
])
def test_a_bad_about_nominal_spec_is_refused_naming_key_value_and_range(tmp_path, body, key, words):
    with pytest.raises(ConfigError) as e:
        _spec(tmp_path, body, draws=2)
    assert e.value.key == key
    assert words in e.value.allowed


def test_about_nominal_needs_a_base_with_markers(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(f'base = "paper"\ndraws = 2\n[distributions]\n{DRAW}\n')
    with pytest.raises(ConfigError) as e:
        sweep.load_spec(p)
    assert e.value.key == "distributions.tool.true_markers" and "at least 2 markers" in e.value.allowed
