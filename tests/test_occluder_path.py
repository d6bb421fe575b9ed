"""Issue #16 (F3): an occluder on the desired path x_d is a pre-flight warning (which occluder, the fraction of a
period inside it), and an outcome whose last period was mostly occluded names the occlusion first."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from rfc import preflight
from rfc.experiments import paper_config, with_changes
from rfc.outcome import occluded_text


def _occluder_findings(occluders):
    rep = preflight.check(with_changes(paper_config(), {"camera": {"sensor": {"occluders": occluders}}}))
    return [f for f in rep.findings if f.check == "occl_path"]


def test_a_pillar_across_the_circle_is_warned_with_its_fraction_of_the_period():
    # the paper circle: centre (3.12, 1.57) V, radius 0.7 V; a pillar x in [3.6, 4.0] holds the arc with
    # cos(phi) >= 0.48 / 0.7: 2 acos(0.6857) / 2 pi = 25.9 % of the period (an independent computation)
    f = _occluder_findings([[-5.0, -5.0, -4.0, -4.0], [3.6, -5.0, 4.0, 5.0]])
    assert len(f) == 1, [x.message for x in f]
    expect = 100 * 2 * math.acos(0.48 / 0.7) / (2 * math.pi)
    assert "occluders[1] = [3.6, -5.0, 4.0, 5.0]" in f[0].message
    assert f"{expect:.0f} % of a period" in f[0].message, (expect, f[0].message)
    assert f[0].level == "warning" and "trajectory" in f[0].fix


def test_an_occluder_off_the_path_or_outside_the_run_is_not_warned():
    assert _occluder_findings([[-5.0, -5.0, -4.0, -4.0]]) == []
    assert _occluder_findings([[3.6, -5.0, 4.0, 5.0, 100.0, 200.0]]) == []  # after the 60 s run
    timed = _occluder_findings([[3.6, -5.0, 4.0, 5.0, 20.0, 20.2]])
    assert len(timed) == 1 and "20 to 20.2 s" in timed[0].message


def _result(why, x, occluders, period=10.0):
    t = np.arange(len(why)) * 0.1
    cfg = {"camera": {"sensor": {"occluders": occluders}}, "sim": {"dt": 0.1, "log_every": 1}}
    setup = SimpleNamespace(trajectory=SimpleNamespace(period=period), cfg=cfg,
                            camera=SimpleNamespace(unit="V"))
    return SimpleNamespace(log={"t": t, "sensor_why": np.asarray(why, float), "x": np.asarray(x, float)}, setup=setup)


def test_the_outcome_names_the_occluder_that_held_most_of_the_last_period():
    n = 300  # 30 s; the last period is the last 10 s (101 rows)
    x = np.tile([3.8, 1.5], (n, 1))
    why = np.zeros(n)
    why[-80:] = 3  # occluded for 80 of the last 101 rows
    text = occluded_text(_result(why, x, [[-5, -5, -4, -4], [3.6, -5.0, 4.0, 5.0]]))
    assert text.startswith("the tip was occluded by camera.sensor.occluders[1] = [3.6, -5.0, 4.0, 5.0] for 79 %")
    why[-80:] = 0
    why[-40:] = 3  # 40 %: not most of the period
    assert occluded_text(_result(why, x, [[3.6, -5.0, 4.0, 5.0]])) == ""
