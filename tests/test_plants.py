"""rfc.plants: the plant protocol, sim.plant, the [plant] keys and the MuJoCo plant.

The MuJoCo plant is checked against Pinocchio (forward dynamics and tip kinematics at random
states, on the SCARA, the UR5 and the Panda), against the analytic effect of each [plant]
key, and in the closed loop against the Pinocchio plant (the paper run, issue #15's
acceptance). Without mujoco installed those tests are skipped; CI installs the extra
(scripts/_env.sh) and runs them.
"""

from __future__ import annotations

import sys

import numpy as np
import pinocchio as pin
import pytest

from rfc import config
from rfc.errors import ConfigError
from rfc.experiments import paper_config, shipped, with_changes
from rfc.plants import MujocoPlant, PinocchioPlant, check_plant, make_plant, mujoco_xml
from rfc.results import summarize
from rfc.setup import build
from rfc.simulation import ClosedLoop, simulate

DT = 1e-3


@pytest.fixture(scope="module")
def paper():
    return build(paper_config())


def mujoco_plant(robot, **kw):
    pytest.importorskip("mujoco")
    return MujocoPlant(robot, DT, **kw)


def _tip_pin(robot, q, v):
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q, v)
    pin.updateFramePlacement(robot.model, data, robot.flange_id)
    vel = pin.getFrameVelocity(robot.model, data, robot.flange_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return data.oMf[robot.flange_id].translation.copy(), vel.linear.copy()


def _random_state(robot, rng):
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    q = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0))
    return q, rng.normal(size=robot.nv), 3.0 * rng.normal(size=robot.nv)


@pytest.mark.parametrize("name", ["paper.toml", "ur5.toml", "panda.toml"])
def test_mujoco_forward_dynamics_and_tip_equal_pinocchio(name):
    """One MuJoCo step from (q, q̇) under τ equals Pinocchio's ABA + semi-implicit Euler, and the
    tip state is Pinocchio's at the same state (the inertias, axes and tool survive the URDF
    import). The Panda's URDF has <dynamics damping="0.003">, which MuJoCo would apply and ABA
    does not: the plant replaces it by plant.damping (0 here)."""
    pytest.importorskip("mujoco")
    setup = build(config.load(shipped(name.removesuffix(".toml"))))
    robot = setup.plant
    mj = mujoco_plant(robot)
    ref = PinocchioPlant(robot)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, v, tau = _random_state(robot, rng)
        mj.reset(q, v)
        p, pv = mj.tip_state(q, v)
        p_ref, pv_ref = _tip_pin(robot, q, v)
        np.testing.assert_allclose(p, p_ref, atol=1e-12)
        np.testing.assert_allclose(pv, pv_ref, atol=1e-11)
        q1, v1 = ref.step(q, v, tau, DT)
        qm, vm = mj.step(q.copy(), v.copy(), tau, DT)
        np.testing.assert_allclose(vm, v1, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(qm, q1, rtol=1e-12, atol=1e-12)


def test_mujoco_damping_armature_friction_and_limits(paper):
    """Each [plant] key against its analytic effect on the SCARA (g = 0)."""
    robot = paper.plant
    rng = np.random.default_rng(2)
    q, v, tau = rng.uniform(-1, 1, 2), rng.normal(size=2), rng.normal(size=2)
    M, C = robot.mass_matrix(q), robot.coriolis_matrix(q, v)
    # viscous damping, implicit in MuJoCo's Euler: (M + dt B)(v1 - v)/dt = τ - C q̇ - B q̇
    b = np.array([0.4, 0.1])
    _, v1 = mujoco_plant(robot, damping=b).step(q.copy(), v.copy(), tau, DT)
    a = np.linalg.solve(M + DT * np.diag(b), tau - C @ v - b * v)
    np.testing.assert_allclose((v1 - v) / DT, a, rtol=1e-8)
    # armature: M + diag(a)
    arm = np.array([0.05, 0.02])
    _, v1 = mujoco_plant(robot, armature=arm).step(q.copy(), v.copy(), tau, DT)
    np.testing.assert_allclose((v1 - v) / DT, np.linalg.solve(M + np.diag(arm), tau - C @ v), rtol=1e-8)
    # Coulomb friction: at rest, a torque below it barely moves the joint (MuJoCo's friction is a
    # soft constraint: it creeps), one above it accelerates it by M⁻¹(τ - friction)
    f = 0.2
    plant = mujoco_plant(robot, friction=f)
    qs, vs = np.array([0.3, 1.0]), np.zeros(2)
    free = mujoco_plant(robot)
    qf, vf = qs.copy(), vs.copy()
    for _ in range(200):
        plant.step(qs, vs, np.array([0.5 * f, 0.0]), DT)
        free.step(qf, vf, np.array([0.5 * f, 0.0]), DT)
    assert np.abs(vs).max() < 0.02 * np.abs(vf).max()
    # above it, friction on joint 1 only: q̈ = M⁻¹(τ - f e₁) exactly; on both joints, joint 2 sticks
    # (its coupling torque is below f) and joint 1 then accelerates at (τ₁ - f) / M₁₁
    qs, vs = np.array([0.3, 1.0]), np.zeros(2)
    Ms = robot.mass_matrix(qs)
    tau = np.array([3.0 * f, 0.0])
    _, v1 = mujoco_plant(robot, friction=[f, 0.0]).step(qs.copy(), vs.copy(), tau, DT)
    np.testing.assert_allclose(v1 / DT, np.linalg.solve(Ms, tau - np.array([f, 0.0])), rtol=1e-6)
    vel = []
    for _ in range(100):
        plant.step(qs, vs, tau, DT)
        vel.append(vs.copy())
    acc = (vel[99] - vel[49]) / (50 * DT)
    assert abs(acc[1]) < 0.01 * abs(acc[0])
    np.testing.assert_allclose(acc[0], (tau[0] - f) / Ms[0, 0], rtol=0.01)
    # limits: a constant torque drives joint 2 into its upper limit (2.5 rad); it stops there
    hi = robot.model.upperPositionLimit[1]
    for limits, beyond in ((True, False), (False, True)):
        p = mujoco_plant(robot, limits=limits)
        ql, vl = np.array([0.0, hi - 0.05]), np.zeros(2)
        for _ in range(1500):
            p.step(ql, vl, np.array([0.0, 1.0]), DT)
        assert bool(ql[1] > hi + 0.05) == beyond, (limits, ql)


def test_the_tip_state_is_mujocos_own(paper):
    """The camera's tip comes from MuJoCo's state: move the tip body in MuJoCo's model only and
    the logged r_t follows MuJoCo, not Pinocchio's plant model."""
    mj = mujoco_plant(paper.plant)
    mj.model.body_pos[mj.tip_body] += np.array([0.0, 0.0, 0.01])  # 1 cm up, MuJoCo only
    log = simulate(paper, duration=0.05, plant=mj).log
    for k in (0, 49):
        p_pin = _tip_pin(paper.plant, log["q"][k], log["qd"][k])[0]
        np.testing.assert_allclose(log["r_t"][k] - p_pin, [0.0, 0.0, 0.01], atol=1e-12)


def test_a_mujoco_nan_stops_the_run_instead_of_a_silent_reset(paper, tmp_path, monkeypatch, capfd):
    """MuJoCo resets its data to qpos0 on a bad q̈ (only a warning); the plant returns NaN instead
    and the loop stops as diverged. MuJoCo's warning goes to stderr, not to a MUJOCO_LOG.TXT in
    the current folder."""
    monkeypatch.chdir(tmp_path)
    mj = mujoco_plant(paper.plant)
    q, v = mj.step(paper.q0.copy(), np.zeros(2), np.array([np.nan, 0.0]), DT)
    assert np.isnan(q).all() and np.isnan(v).all()
    assert "MuJoCo warning: Nan, Inf or huge value in QACC" in capfd.readouterr().err
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    loop = ClosedLoop(paper, plant=mj)
    loop.control_fast()
    assert loop.advance(np.array([0.0, 0.0])) is True
    assert loop.advance(np.array([np.nan, 0.0])) is False  # simulate's divergence check

def test_sim_plant_builds_the_named_plant_and_the_controller_is_not_told(paper):
    pytest.importorskip("mujoco")
    s = build(with_changes(paper_config(), {"sim": {"plant": "mujoco"}, "plant": {"damping": [0.05, 0.07],
                                                                                     "friction": 0.02}}))
    assert isinstance(s.physics, MujocoPlant) and isinstance(paper.physics, PinocchioPlant)
    np.testing.assert_array_equal(s.physics.damping, [0.05, 0.07])
    np.testing.assert_array_equal(s.physics.friction, [0.02, 0.02])
    # the controller's build depends on nothing of [plant]: the same gains and initial estimates
    ref = build(paper_config())
    for key in ("theta_d", "theta_k", "theta_z"):
        np.testing.assert_array_equal(getattr(s.controller, key), getattr(ref.controller, key))
    np.testing.assert_array_equal(s.controller.gains.K_s, ref.controller.gains.K_s)
    assert s.cfg["_design"] == ref.cfg["_design"]
    assert ClosedLoop(s).plant is s.physics


def test_plant_keys_bad_input():
    base = paper_config()
    with pytest.raises(ConfigError, match="sim.plant") as e:
        config.validate({**_raw(base), "sim": {"plant": "bullet"}})
    assert "'mujoco'" in str(e.value)
    for bad in (-0.1, [0.1, -1.0], [], "lots", float("nan")):
        with pytest.raises(ConfigError, match="plant.damping"):
            config.validate({**_raw(base), "plant": {"damping": bad}})
    ok = config.validate({**_raw(base), "plant": {"friction": [0.1, 0.2], "armature": 1}})
    assert ok["plant"]["friction"] == [0.1, 0.2] and ok["plant"]["armature"] == 1.0
    robot = build(paper_config()).plant
    cfg = with_changes(paper_config(), {"sim": {"plant": "mujoco"}, "plant": {"damping": [0.1, 0.2, 0.3]}})
    with pytest.raises(ConfigError, match=r"plant.damping.*2 numbers"):
        make_plant(cfg, robot)
    # the Pinocchio plant cannot honour them: refused, never ignored
    for key, val in (("damping", 0.05), ("friction", [0.0, 0.1]), ("armature", 0.01), ("limits", True)):
        with pytest.raises(ConfigError, match=f"plant.{key}.*sim.plant = \"mujoco\""):
            make_plant(with_changes(paper_config(), {"plant": {key: val}}), robot)


def _raw(cfg: dict) -> dict:
    """A config as a user writes it (no '_source')."""
    return {k: v for k, v in cfg.items() if not k.startswith("_")}


def test_missing_mujoco_is_a_config_error_naming_sim_plant(monkeypatch):
    robot = build(paper_config()).plant
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    with pytest.raises(ConfigError, match=r"sim.plant.*regional-feedback-control\[mujoco\]"):
        make_plant(with_changes(paper_config(), {"sim": {"plant": "mujoco"}}), robot)


def test_mujoco_xml_keeps_the_tip_and_drops_meshes(paper):
    xml = mujoco_xml(build(config.load(shipped("ur5"))).plant)
    assert "<mesh" not in xml and "<visual" not in xml and "<collision" not in xml
    assert 'fusestatic="false"' in xml and 'balanceinertia="false"' in xml
    check_plant(mujoco_plant(paper.plant), 2, 2)


def test_paper_run_on_mujoco_agrees_with_pinocchio(paper):
    """Issue #15's acceptance: the paper's 60 s run on the MuJoCo plant within 2 % of the
    Pinocchio plant's RMS error over the last period and 0.01 s in entry time (measured:
    docs/plants.md)."""
    pytest.importorskip("mujoco")
    ref = summarize(simulate(paper))
    mj = summarize(simulate(build(with_changes(paper_config(), {"sim": {"plant": "mujoco"}}))))
    assert ref["outcome"] == mj["outcome"] == "tracked"
    assert abs(mj["entered_view_s"] - ref["entered_view_s"]) <= 0.01
    assert abs(mj["rms_error_last_period"] / ref["rms_error_last_period"] - 1) <= 0.02


def test_robustness_mujoco_is_the_robustness_set_on_mujoco():
    """rfc/experiments/robustness_mujoco.toml draws the same 200 truths as robustness.toml; each
    run differs only in sim.plant = "mujoco" and the unmodelled friction of issue #15."""
    from rfc.sweep import load_spec, plan

    here = shipped("robustness").parent
    a, b = plan(load_spec(here / "robustness.toml")), plan(load_spec(here / "robustness_mujoco.toml"))
    assert len(a) == len(b) == 200
    for ra, rb in zip(a, b):
        assert ra.values == rb.values
        ca, cb = dict(ra.config), dict(rb.config)
        assert cb["sim"] == {**ca["sim"], "plant": "mujoco"}
        assert cb["plant"] == {**ca["plant"], "damping": 0.05, "friction": 0.02}
        assert {k: v for k, v in ca.items() if k not in ("sim", "plant", "name", "description")} == \
            {k: v for k, v in cb.items() if k not in ("sim", "plant", "name", "description")}


def test_mujoco_fast_path_equals_its_protocol_methods(paper):
    """MujocoPlant.bind (mj_step1 in tip_state, mj_step2 in advance) gives the run that its
    plain tip_state/step methods give (a wrapper without bind), with friction in the solver; an
    advance without a tip_state before it starts from the current state."""
    class Plain:
        def __init__(self, plant):
            self.plant, self.nq, self.nv = plant, plant.nq, plant.nv

        def reset(self, q, v):
            self.plant.reset(q, v)

        def tip_state(self, q, v):
            return self.plant.tip_state(q, v)

        def step(self, q, v, tau, dt):
            return self.plant.step(q, v, tau, dt)

    kw = dict(damping=0.05, friction=0.02)
    fast = simulate(paper, duration=2.0, plant=mujoco_plant(paper.plant, **kw)).log
    plain = simulate(paper, duration=2.0, plant=Plain(mujoco_plant(paper.plant, **kw))).log
    for key in ("q", "qd", "r_t", "tau"):
        np.testing.assert_allclose(fast[key], plain[key], rtol=0, atol=1e-12, err_msg=key)
    mj = mujoco_plant(paper.plant)
    loop = ClosedLoop(paper, plant=mj)
    tau = np.array([0.3, -0.2])
    assert loop.advance(tau) and loop.advance(tau)
    q, v = paper.q0.copy(), paper.qd0.copy()
    ref = mujoco_plant(paper.plant)
    ref.reset(q, v)
    for _ in range(2):
        ref.step(q, v, tau, DT)
    np.testing.assert_allclose(loop.q, q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(loop.v, v, rtol=0, atol=1e-15)


def test_two_loops_may_share_one_mujoco_plant():
    """Two loops stepping in turn on one MujocoPlant each get the run they get alone (each
    advance re-reads its own state when the other loop ran mj_step1 in between)."""
    pytest.importorskip("mujoco")
    cfg = with_changes(paper_config(), {"sim": {"plant": "mujoco"}})
    a, b, alone = build(cfg), build(with_changes(cfg, {"start": {"qd": [0.2, -0.1]}})), build(cfg)
    shared = a.physics
    la, lb, lc = ClosedLoop(a, plant=shared), ClosedLoop(b, plant=shared), ClosedLoop(alone)
    for _ in range(300):  # both loops' camera + controller, then both plants' steps
        ta, tb = la.control_fast()[2], lb.control_fast()[2]
        assert la.advance(ta) and lb.advance(tb)
        lc.step()
    np.testing.assert_allclose(la.q, lc.q, rtol=0, atol=1e-14)
    np.testing.assert_allclose(la.v, lc.v, rtol=0, atol=1e-14)
    assert np.abs(lb.q - la.q).max() > 1e-3  # b really ran another motion


def test_rfc_check_refuses_the_mujoco_plant_where_the_run_would():
    """The newcomer's Kinova on MuJoCo: `rfc check` said feasible, `rfc run` then refused it (nq ≠ nv).
    The pre-flight now refuses it first, naming sim.plant; a SCARA on MuJoCo still checks."""
    from rfc import config, preflight
    from rfc.errors import ConfigError
    from rfc.experiments import shipped

    cfg = config.load(shipped("kinova"))
    cfg["sim"]["plant"] = "mujoco"
    with pytest.raises(ConfigError, match="sim.plant.*nq = 9, nv = 6"):
        preflight.check(cfg)
    ok = config.load(shipped("paper"))
    ok["sim"]["plant"] = "mujoco"
    assert not preflight.check(ok).infeasible
