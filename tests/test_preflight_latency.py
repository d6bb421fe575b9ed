"""`rfc check` hints to declare the camera's latency (a newcomer set camera.sensor.latency_s only)."""

from __future__ import annotations

from rfc import preflight
from rfc.experiments import paper_config, with_changes


def _latency(cfg):
    return [f for f in preflight.check(cfg).findings if f.check == "latency"]


def test_an_undeclared_camera_latency_is_a_warning_naming_both_keys():
    rep = preflight.check(with_changes(paper_config(), {"camera": {"sensor": {"latency_s": 0.03}}}))
    found = [f for f in rep.findings if f.check == "latency"]
    assert len(found) == 1 and found[0].level == "warning"
    msg = found[0].message
    assert "camera.sensor.latency_s = 0.03 s" in msg and "controller.latency_s = 0" in msg
    assert "controller.latency_s" in found[0].fix
    assert any(w.startswith("latency: camera.sensor.latency_s") for w in rep.summary()["warnings"])
    assert "[warn] latency: camera.sensor.latency_s = 0.03 s" in rep.text()
    assert not rep.infeasible or all(f.check != "latency" for f in rep.infeasible)


def test_a_declared_latency_or_none_at_all_gives_no_warning():
    declared = _latency(with_changes(paper_config(), {"camera": {"sensor": {"latency_s": 0.03}},
                                                      "controller": {"latency_s": 0.03}}))
    assert [f.level for f in declared] == ["ok"] and "controller.latency_s = 0.03 s" in declared[0].message
    assert _latency(paper_config()) == []  # the paper's camera has no latency: nothing to say
