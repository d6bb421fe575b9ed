"""Extensibility by test (issue #15): a plant written here, outside rfc, runs in rfc's loop.

:class:`ViscousPlant` has only the plant protocol of :mod:`rfc.plants` (nq, nv, reset,
tip_state, step; no ``bind``): Pinocchio's ABA with a viscous joint friction τ_f = −b q̇
that the controller is not told. Its effect is checked against the analytic equations
(M q̈ = τ − b q̇ − C q̇ − g; free motion loses kinetic energy at the rate b |q̇|²), and the
loop is shown to integrate exactly this object.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rfc.experiments import paper_config
from rfc.setup import build
from rfc.simulation import ClosedLoop, simulate


class ViscousPlant:
    """M q̈ + C q̇ + g = τ − b q̇ by Pinocchio's ABA, semi-implicit Euler (a user's own plant)."""

    def __init__(self, robot, b: float):
        self.model, self.data = robot.model, robot.model.createData()
        self.tip = robot.flange_id
        self.nq, self.nv = robot.nq, robot.nv
        self.b = float(b)
        self.resets = 0
        self.steps = 0

    def reset(self, q, v):
        self.resets += 1
        self.steps = 0

    def tip_state(self, q, v):
        pin.forwardKinematics(self.model, self.data, q, v)
        pin.updateFramePlacement(self.model, self.data, self.tip)
        vel = pin.getFrameVelocity(self.model, self.data, self.tip, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return self.data.oMf[self.tip].translation.copy(), vel.linear.copy()

    def step(self, q, v, tau, dt):
        self.steps += 1
        a = pin.aba(self.model, self.data, q, v, tau - self.b * v)
        v = v + dt * a
        return q + dt * v, v


@pytest.fixture(scope="module")
def setup():
    return build(paper_config())


def test_own_plant_follows_the_analytic_equations(setup):
    robot = setup.plant
    plant = ViscousPlant(robot, b=0.3)
    rng = np.random.default_rng(3)
    q, v, tau = rng.uniform(-1, 1, 2), rng.normal(size=2), rng.normal(size=2)
    dt = 1e-3
    _, v1 = plant.step(q, v, tau, dt)
    a = np.linalg.solve(robot.mass_matrix(q), tau - 0.3 * v - robot.coriolis_matrix(q, v) @ v - robot.gravity(q))
    np.testing.assert_allclose((v1 - v) / dt, a, rtol=1e-10)
    # free motion (the SCARA's axes are vertical: g = 0): dE/dt = -b |q̇|², integrated over 0.5 s
    b = 0.3
    q, v = np.array([0.3, 1.2]), np.array([2.0, -1.5])
    E0 = 0.5 * v @ robot.mass_matrix(q) @ v
    lost = 0.0
    for _ in range(500):
        qn, vn = plant.step(q, v, np.zeros(2), dt)
        lost += dt * b * (0.5 * (v @ v + vn @ vn))
        q, v = qn, vn
    E1 = 0.5 * v @ robot.mass_matrix(q) @ v
    assert lost > 0.1 * E0  # a visible effect, not round-off
    assert abs((E0 - E1) - lost) < 0.01 * lost


def test_own_plant_runs_in_the_loop(setup):
    """simulate(setup, plant=obj): the log is this plant's trajectory under the logged τ, and its
    friction changes the run (the default plant's run differs)."""
    plant = ViscousPlant(setup.plant, b=0.5)
    result = simulate(setup, duration=3.0, plant=plant)
    log = result.log
    assert plant.resets == 1 and plant.steps == 3000
    for k in (0, 700, 2999):  # replay one step of the object from each logged state
        qn, vn = ViscousPlant(setup.plant, b=0.5).step(log["q"][k], log["qd"][k], log["tau"][k], 1e-3)
        np.testing.assert_allclose(log["q"][k + 1], qn, rtol=0, atol=1e-14)
        np.testing.assert_allclose(log["qd"][k + 1], vn, rtol=0, atol=1e-12)
        np.testing.assert_allclose(log["r_t"][k], plant.tip_state(log["q"][k], log["qd"][k])[0], atol=1e-15)
    default = simulate(setup, duration=3.0).log
    assert np.abs(default["q"][-1] - log["q"][-1]).max() > 1e-4
    # with b = 0 the object is the default plant: the same run to round-off
    same = simulate(setup, duration=3.0, plant=ViscousPlant(setup.plant, b=0.0)).log
    np.testing.assert_allclose(same["q"], default["q"], rtol=0, atol=1e-9)


def test_a_plant_without_the_protocol_is_refused(setup):
    class NoStep:
        nq = nv = 2

        def reset(self, q, v):
            pass

        def tip_state(self, q, v):
            return np.zeros(3), np.zeros(3)

    with pytest.raises(TypeError, match="lacks step"):
        ClosedLoop(setup, plant=NoStep())
    wrong = ViscousPlant(setup.plant, 0.0)
    wrong.nv = 3
    with pytest.raises(ValueError, match="nv = 3"):
        simulate(setup, duration=0.01, plant=wrong)


class NaNPlant(ViscousPlant):
    """A user's plant whose step breaks: q[0] becomes NaN at its 50th step (q_dot stays finite)."""

    def step(self, q, v, tau, dt):
        q1, v1 = super().step(q, v, tau, dt)
        if self.steps >= 50:
            q1 = q1.copy()
            q1[0] = np.nan
        return q1, v1


def test_a_plant_returning_nan_is_named_as_a_state_that_is_not_finite(setup):
    """The newcomer read "|q_dot| = 0 rad/s > sim.max_joint_speed = 100.0" for a NaN in q."""
    from rfc.errors import DivergenceError

    with pytest.raises(DivergenceError) as e:
        simulate(setup, duration=1.0, plant=NaNPlant(setup.plant, b=0.0))
    msg = str(e.value)
    dt = setup.cfg["sim"]["dt"]
    assert "the state is not finite: q[0] = nan" in msg, msg
    assert f"diverged at t = {50 * dt:.4f} s" in msg, msg  # the 50th step ends at 50 dt
    assert "max_joint_speed" not in msg and "q_dot[" not in msg


def test_the_docs_example_runs(tmp_path, monkeypatch):
    """docs/plants.md "Your own plant from Python", run as written (in a scratch folder)."""
    import re
    from pathlib import Path

    from rfc.outcome import OUTCOMES

    text = (Path(__file__).parents[1] / "docs" / "plants.md").read_text()
    code = re.search(r"## Your own plant from Python.*?```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "docs/plants.md", "exec"), scope)
    assert scope["summary"]["outcome"] in OUTCOMES
    assert scope["result"].setup is scope["setup"]
    assert {"paths.png", "image.png", "error.png"} <= {p.name for p in (tmp_path / "runs" / "my_plant").iterdir()}
    # the plant's tip is the true tool tip, setup.plant's "flange" (not the nominal arm's flange)
    plant = scope["setup"].plant
    assert plant.model.frames[plant.flange_id].name == "tool_tip"


class DelayPlant(ViscousPlant):
    """τ applied ``delay`` steps late: keeps the arrays it is given (a user's delay line, newcomer #15's F1)."""

    def __init__(self, robot, delay: int):
        super().__init__(robot, b=0.0)
        self.kept = []
        self.delay = delay

    def step(self, q, v, tau, dt):
        self.kept.append(tau)
        applied = self.kept[-1 - self.delay] if len(self.kept) > self.delay else np.zeros_like(tau)
        return super().step(q, v, applied, dt)


def test_a_plant_keeps_the_torques_it_was_given(setup):
    """The loop's τ buffer is reused every step; the plant gets its own copy, so a kept τ is the one of its step:
    each kept array equals the logged τ of its step, and the delayed run differs from the undelayed one."""
    plant = DelayPlant(setup.plant, delay=5)
    result = simulate(setup, duration=0.5, plant=plant)
    kept = np.array(plant.kept)
    assert len({id(a) for a in plant.kept}) == len(plant.kept)  # a new array every step
    np.testing.assert_array_equal(kept[:len(result.log["tau"])], result.log["tau"][:len(kept)])
    undelayed = simulate(setup, duration=0.5, plant=DelayPlant(setup.plant, delay=0)).log
    assert np.abs(undelayed["q"][-1] - result.log["q"][-1]).max() > 1e-6
