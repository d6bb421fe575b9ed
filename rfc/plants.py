"""Plants: the simulated true robot that the closed loop integrates (issue #15, item 4).

A plant is any object with the **plant protocol** (:class:`PlantProtocol`); the loop
(:class:`rfc.simulation.ClosedLoop`) receives one and never builds it:

``nq``, ``nv``
    the sizes of q (rad, m for prismatic joints) and q̇ (rad/s), those of the true robot
    ``setup.plant`` (and of the controller's arm).
``reset(q, v)``
    put the plant at q, q̇ (called before the first step and on :meth:`ClosedLoop.reset`).
``tip_state(q, v) -> (p, ṗ)``
    the true tool tip's position p (m, world frame, shape (3,)) and linear velocity ṗ
    (m/s, world frame) at the state (q, q̇): what the camera sees.
``step(q, v, tau, dt) -> (q⁺, v⁺)``
    advance from t to t + dt (s) under the joint torques τ (N·m, held over the step) and
    return the state at t + dt; it may update ``q`` and ``v`` in place and return them.

Optional, for speed: ``bind(q, v, dt, max_speed) -> (tip_state, advance)``, two closures
over the loop's own arrays ``q``, ``v`` (updated in place): ``tip_state()`` returns
(p, ṗ) at the current state and ``advance(tau)`` steps in place and returns False once
q is not finite or some |q̇| > ``max_speed`` (rad/s). :class:`PinocchioPlant` has it (the
fused Pinocchio path, what ``scripts/bench.py`` times); a plant without it gets the
protocol's methods wrapped by the loop.

Two plants ship, chosen by ``sim.plant`` (:func:`make_plant`):

* :class:`PinocchioPlant` (``"pinocchio"``, the default): M q̈ + C q̇ + g = τ (eq. 8) by
  Pinocchio's ABA, semi-implicit Euler at ``sim.dt``.
* :class:`MujocoPlant` (``"mujoco"``, the optional extra
  ``pip install "regional-feedback-control[mujoco]"``): the same true URDF and tool compiled
  by MuJoCo, with the ``[plant]`` keys ``damping``, ``friction``, ``armature`` and
  ``limits`` that the controller is never told (docs/plants.md).
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Callable, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin
from numba import njit

from .errors import ConfigError

__all__ = ["PlantProtocol", "PinocchioPlant", "MujocoPlant", "make_plant", "check_plant", "bind_plant",
           "protocol_closures", "mujoco_available", "mujoco_xml", "plant_vector", "PLANT_KINDS"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: The values of ``sim.plant``.
PLANT_KINDS = ("pinocchio", "mujoco")


@runtime_checkable
class PlantProtocol(Protocol):
    """What :class:`rfc.simulation.ClosedLoop` needs of a plant (module docstring: units)."""

    nq: int
    nv: int

    def reset(self, q: np.ndarray, v: np.ndarray) -> None: ...

    def tip_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]: ...


@njit(cache=True)
def _euler(q, v, a, dt, max_speed):
    """v ← v + dt a, q ← q + dt v in place (PinocchioPlant.step's arithmetic); True while q is
    finite and every |v| ≤ max_speed."""
    ok = True
    for i in range(v.shape[0]):
        v[i] = v[i] + dt * a[i]
        if not abs(v[i]) <= max_speed:
            ok = False
    for i in range(q.shape[0]):
        q[i] = q[i] + dt * v[i]
        if not np.isfinite(q[i]):
            ok = False
    return ok


@njit(cache=True)
def _mj_put(qpos, qvel, q, v):
    """MuJoCo's qpos, qvel ← q, v (the same joint order)."""
    for i in range(q.shape[0]):
        qpos[i] = q[i]
    for i in range(v.shape[0]):
        qvel[i] = v[i]


@njit(cache=True)
def _mj_force(qfrc, tau, warn, bad):
    """qfrc_applied ← τ and the warning counters ``bad`` cleared, before ``mj_step2``."""
    for i in range(tau.shape[0]):
        qfrc[i] = tau[i]
    for w in bad:
        warn[w] = 0


@njit(cache=True)
def _mj_take(q, v, qpos, qvel, warn, bad, max_speed):
    """q, v ← MuJoCo's qpos, qvel after a step (NaN when MuJoCo flagged a bad state and reset its
    data); True while q is finite and every |v| ≤ max_speed."""
    for w in bad:
        if warn[w] != 0:
            q[:] = np.nan
            v[:] = np.nan
            return False
    ok = True
    for i in range(v.shape[0]):
        v[i] = qvel[i]
        if not abs(v[i]) <= max_speed:
            ok = False
    for i in range(q.shape[0]):
        q[i] = qpos[i]
        if not np.isfinite(q[i]):
            ok = False
    return ok


@njit(cache=True)
def _state_ok(q, v, max_speed):
    """True while q and v are finite and every |v| ≤ max_speed (the divergence check for a plant
    without ``bind``)."""
    for i in range(v.shape[0]):
        if not abs(v[i]) <= max_speed:
            return False
    for i in range(q.shape[0]):
        if not np.isfinite(q[i]):
            return False
    return True


class PinocchioPlant:
    """The true robot with the true tool, integrated by ABA (no controller knowledge).

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ (eq. 8), q̈ by ``pinocchio.aba``, then semi-implicit Euler
    q̇ ← q̇ + dt q̈, q ← q ⊕ dt q̇. No friction, no armature, no joint limits.

    Args:
        robot: a :class:`rfc.robot.RobotModel` of the plant whose flange frame is the
            tool tip (``tool_tip`` from :func:`rfc.tool.attach_tool`).
        saturate: kept for compatibility; the loop clips τ to ``effort`` (N·m) when
            ``sim.saturate`` is set (the proof assumes no saturation).
    """

    def __init__(self, robot, saturate: bool = False):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.tip_id = robot.flange_id
        self.nq, self.nv = int(robot.nq), int(robot.nv)
        self.saturate = bool(saturate)
        self.effort = robot.effort_limit.copy()
        self._euclidean = robot.nq == robot.nv
        self._tip = self.data.oMf[self.tip_id]

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """Nothing to reset: the state is the loop's (q, q̇); ABA keeps no memory between steps."""

    def tip_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True tool-tip position (m) and linear velocity (m/s), world frame.

        The position is a view into Pinocchio's ``data`` that the next call overwrites."""
        pin.forwardKinematics(self.model, self.data, q, v)
        pin.updateFramePlacement(self.model, self.data, self.tip_id)
        vel = pin.getFrameVelocity(self.model, self.data, self.tip_id, _LWA)
        return self._tip.translation, vel.linear

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Semi-implicit Euler step of M q̈ + C q̇ + g = τ (eq. 8) by ABA; returns new arrays."""
        a = pin.aba(self.model, self.data, q, v, tau)
        v = v + dt * a
        q = q + dt * v if self._euclidean else pin.integrate(self.model, q, dt * v)
        return q, v

    def step_inplace(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float,
                     max_speed: float = np.inf) -> bool:
        """:meth:`step` into ``q`` and ``v``; returns True while q is finite and every |q̇| ≤ ``max_speed``."""
        a = pin.aba(self.model, self.data, q, v, tau)
        if self._euclidean:
            return _euler(q, v, a, dt, max_speed)
        v += dt * a
        q[:] = pin.integrate(self.model, q, dt * v)
        return bool(np.all(np.isfinite(q)) and np.all(np.abs(v) <= max_speed))

    def bind(self, q: np.ndarray, v: np.ndarray, dt: float, max_speed: float) -> tuple[Callable, Callable]:
        """The fast path: :meth:`tip_state` and :meth:`step_inplace` as closures over ``q``, ``v``
        and this plant's Pinocchio objects (no attribute look-ups per step)."""
        model, data, tip_id, tip = self.model, self.data, self.tip_id, self._tip
        fk, ufp, gfv, aba, lwa = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity, pin.aba, _LWA

        def tip_state():
            fk(model, data, q, v)
            ufp(model, data, tip_id)
            return tip.translation, gfv(model, data, tip_id, lwa).linear

        if self._euclidean:
            def advance(tau):
                return _euler(q, v, aba(model, data, q, v, tau), dt, max_speed)
        else:
            step_inplace = self.step_inplace

            def advance(tau):
                return step_inplace(q, v, tau, dt, max_speed)
        return tip_state, advance


def check_plant(plant, nq: int, nv: int) -> None:
    """TypeError naming what ``plant`` lacks of the plant protocol, or ValueError when its sizes
    are not (``nq``, ``nv``) of the true robot."""
    missing = [name for name in ("reset", "tip_state", "step") if not callable(getattr(plant, name, None))]
    missing += [name for name in ("nq", "nv") if not isinstance(getattr(plant, name, None), (int, np.integer))]
    if missing:
        raise TypeError(f"a plant needs the plant protocol (rfc.plants.PlantProtocol: nq, nv, reset(q, v), "
                        f"tip_state(q, v), step(q, v, tau, dt)); {type(plant).__name__} lacks {', '.join(missing)}")
    if (int(plant.nq), int(plant.nv)) != (nq, nv):
        raise ValueError(f"the plant {type(plant).__name__} has nq = {plant.nq}, nv = {plant.nv}; the true robot "
                         f"has nq = {nq}, nv = {nv}")


def bind_plant(plant, q: np.ndarray, v: np.ndarray, dt: float, max_speed: float) -> tuple[Callable, Callable]:
    """(tip_state(), advance(tau) -> bool) for the loop: the plant's own ``bind`` when it has one,
    else :func:`protocol_closures`."""
    if callable(getattr(plant, "bind", None)):
        return plant.bind(q, v, dt, max_speed)
    return protocol_closures(plant, q, v, dt, max_speed)


def protocol_closures(plant, q: np.ndarray, v: np.ndarray, dt: float, max_speed: float) -> tuple[Callable, Callable]:
    """Closures over the plant protocol's own methods: ``tip_state()`` = ``plant.tip_state(q, v)``;
    ``advance(tau)`` copies ``plant.step(q, v, tau, dt)`` into q, v, then the divergence check
    (False once q or q̇ is not finite or some |q̇| > ``max_speed``). The plant gets its own copy of τ: the
    loop's τ is one buffer overwritten every step, so a plant that keeps the array it is given (a delay
    line, a log) would otherwise see every kept τ change to the latest."""
    tip_of, step = plant.tip_state, plant.step

    def tip_state():
        p, pv = tip_of(q, v)
        return np.asarray(p, dtype=float), np.asarray(pv, dtype=float)

    def advance(tau):
        qn, vn = step(q, v, tau.copy(), dt)
        if qn is not q:
            q[:] = qn
        if vn is not v:
            v[:] = vn
        return _state_ok(q, v, max_speed)

    return tip_state, advance


def plant_vector(cfg: dict, key: str, n: int) -> np.ndarray:
    """``plant.<key>`` as n numbers (one number is every joint's); ConfigError for another length."""
    v = cfg["plant"][key]
    if isinstance(v, list):
        if len(v) != n:
            raise ConfigError(f"plant.{key}", v, f"one number >= 0 or {n} numbers >= 0 (one per joint)")
        return np.array(v, dtype=float)
    return np.full(n, float(v))


def plant_values(cfg: dict, n: int) -> dict:
    """The ``[plant]`` keys damping, friction, armature as n numbers each, checked against ``sim.plant``
    for an arm of n joints: the one validation that :func:`make_plant` (``rfc run``) and
    :func:`rfc.preflight.check` (``rfc check``) share.

    Raises ConfigError naming ``plant.<key>`` for a list of another length than n, and for a
    non-zero damping, friction, armature or ``limits = true`` with ``sim.plant = "pinocchio"``
    (its ABA plant has none of them; nothing is silently ignored)."""
    pc = cfg["plant"]
    values = {key: plant_vector(cfg, key, n) for key in ("damping", "friction", "armature")}
    if cfg["sim"]["plant"] == "pinocchio":
        for key, val in values.items():
            if np.any(val != 0.0):
                raise ConfigError(f"plant.{key}", pc[key], "0 with sim.plant = \"pinocchio\" (its ABA plant has no "
                                  "joint friction or armature); set sim.plant = \"mujoco\" for an unmodelled "
                                  "friction or armature")
        if pc["limits"]:
            raise ConfigError("plant.limits", True, "false with sim.plant = \"pinocchio\" (its ABA plant has no "
                              "joint limits); set sim.plant = \"mujoco\" for joint limits")
    return values


def mujoco_available() -> bool:
    """True when ``import mujoco`` works (the optional extra is installed)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def make_plant(cfg: dict, robot):
    """The plant ``sim.plant`` names, for the true robot ``robot`` (:class:`rfc.robot.RobotModel`
    of the URDF with the true tool), with the ``[plant]`` keys of ``cfg``.

    Raises ConfigError naming ``sim.plant`` when mujoco is asked for and not installed, and
    naming a ``plant.*`` key that the Pinocchio plant cannot honour (it has no friction,
    armature or limits; nothing is silently ignored)."""
    kind = cfg["sim"]["plant"]
    pc = cfg["plant"]
    values = plant_values(cfg, robot.nv)
    if kind == "pinocchio":
        return PinocchioPlant(robot, saturate=cfg["sim"]["saturate"])
    if kind == "mujoco":
        if not mujoco_available():
            raise ConfigError("sim.plant", kind, "\"pinocchio\", or \"mujoco\" once the optional extra is installed: "
                              "pip install \"regional-feedback-control[mujoco]\" (import mujoco failed)")
        return MujocoPlant(robot, cfg["sim"]["dt"], limits=pc["limits"], **values)
    raise ConfigError("sim.plant", kind, "one of " + ", ".join(repr(k) for k in PLANT_KINDS))


def mujoco_xml(robot) -> str:
    """The URDF of ``robot`` as MuJoCo should compile it for dynamics only.

    Every ``<visual>`` and ``<collision>`` is removed (meshes are not needed and their files may
    not resolve), joints that Pinocchio locked (``robot.locked_joints``) become fixed at 0 (their
    neutral position), any ``<mujoco>`` element is replaced by one ``<compiler>`` with
    ``fusestatic="false"`` (the tool-tip link stays a body; MuJoCo fuses fixed joints of a URDF
    by default), ``discardvisual="true"``, ``balanceinertia="false"`` (an inertia is used as
    written, as Pinocchio does; a non-physical one is refused by MuJoCo, not changed) and
    ``inertiafromgeom="false"`` (only ``<inertial>`` elements carry mass)."""
    from lxml import etree

    root = etree.fromstring(robot.urdf_xml.encode("utf-8"))
    for el in root.findall("mujoco"):
        root.remove(el)
    for link in root.findall("link"):
        for el in link.findall("visual") + link.findall("collision"):
            link.remove(el)
    locked = set(robot.locked_joints)
    for joint in root.findall("joint"):
        if joint.get("name") in locked:
            joint.set("type", "fixed")
    mj = etree.Element("mujoco")
    etree.SubElement(mj, "compiler", discardvisual="true", fusestatic="false", balanceinertia="false",
                     inertiafromgeom="false", angle="radian")
    root.insert(0, mj)
    return etree.tostring(root, encoding="unicode")


#: MuJoCo's last warnings (text), when rfc's handler is installed (:func:`_own_mujoco_warnings`).
MUJOCO_WARNINGS: deque = deque(maxlen=20)


def _mujoco_warning(text: str) -> None:
    MUJOCO_WARNINGS.append(text)
    print(f"[rfc] MuJoCo warning: {text}", file=sys.stderr)


def _own_mujoco_warnings(mujoco) -> None:
    """Route MuJoCo's warnings to stderr and :data:`MUJOCO_WARNINGS`, unless the process already
    set a handler: MuJoCo's default writes each warning to a file MUJOCO_LOG.TXT in the current
    folder as well as to stdout (docs/quirks.md)."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_mujoco_warning)


class MujocoPlant:
    """The true robot with the true tool compiled by MuJoCo from the same URDF (optional extra).

    τ is applied as generalised forces (``qfrc_applied``); MuJoCo adds the joint damping
    (``dof_damping``, N·m·s/rad: τ_d = −b q̇), the Coulomb friction (``dof_frictionloss``, N·m,
    a constraint of the solver) and the armature (``dof_armature``, kg·m², added to the
    diagonal of M) of the ``[plant]`` keys, and the URDF's joint limits when ``limits``.
    The integrator is MuJoCo's ``Euler`` at ``dt`` (semi-implicit, as the Pinocchio plant's,
    with the damping implicit). The tip state comes from MuJoCo's own kinematics of the
    ``tool_tip`` body (``xpos`` and ``mj_jacBody``), not from Pinocchio.

    Args:
        robot: :class:`rfc.robot.RobotModel` of the true robot + tool (its ``urdf_xml``, its
            flange frame = the tip body's name, its joint names and order).
        dt: the time step (s), ``sim.dt``.
        damping, friction, armature: one number per joint (N·m·s/rad, N·m, kg·m²), each ≥ 0,
            in the order of ``robot``'s joints. The URDF's own ``<dynamics>`` values are replaced
            by these (Pinocchio's ABA ignores them; see docs/quirks.md).
        limits: enforce the URDF's joint ranges (MuJoCo's soft limit constraints).
    """

    def __init__(self, robot, dt: float, damping=0.0, friction=0.0, armature=0.0, limits: bool = False):
        import mujoco

        self._mj = mujoco
        _own_mujoco_warnings(mujoco)
        if robot.nq != robot.nv:
            raise ConfigError("sim.plant", "mujoco", f"a robot whose joints are each one coordinate (nq = nv); "
                              f"this one has nq = {robot.nq}, nv = {robot.nv} (continuous or floating joints): "
                              "use sim.plant = \"pinocchio\"")
        self.robot = robot
        self.nq, self.nv = int(robot.nq), int(robot.nv)
        try:
            self.model = mujoco.MjModel.from_xml_string(mujoco_xml(robot))
        except ValueError as exc:
            raise ConfigError("sim.plant", "mujoco", f"a URDF that MuJoCo compiles; MuJoCo says: {exc}") from None
        m = self.model
        m.opt.timestep = float(dt)
        m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        names = [robot.model.names[j] for j in range(1, robot.model.njoints)]
        mj_names = [m.joint(i).name for i in range(m.njnt)]
        if sorted(names) != sorted(mj_names) or m.nq != self.nq or m.nv != self.nv:
            raise ConfigError("sim.plant", "mujoco", f"MuJoCo's model of the URDF to have the joints {names}; it has "
                              f"{mj_names} (nq = {m.nq}, nv = {m.nv})")
        ids = [mj_names.index(nm) for nm in names]
        self._qadr = np.array([m.jnt_qposadr[i] for i in ids])
        self._dadr = np.array([m.jnt_dofadr[i] for i in ids])
        self._identity = bool(np.array_equal(self._qadr, np.arange(self.nq)) and
                              np.array_equal(self._dadr, np.arange(self.nv)))
        vals = {}
        for key, val in (("damping", damping), ("friction", friction), ("armature", armature)):
            arr = np.broadcast_to(np.asarray(val, dtype=float), (self.nv,)).copy()
            if not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ConfigError(f"plant.{key}", val, "numbers >= 0, one or one per joint")
            vals[key] = arr
        m.dof_damping[self._dadr] = vals["damping"]
        m.dof_frictionloss[self._dadr] = vals["friction"]
        m.dof_armature[self._dadr] = vals["armature"]
        self.damping, self.friction, self.armature = vals["damping"], vals["friction"], vals["armature"]
        self.limits = bool(limits)
        if not self.limits:
            m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        tip_name = robot.model.frames[robot.flange_id].name
        self.tip_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, tip_name)
        if self.tip_body < 0:
            raise ConfigError("sim.plant", "mujoco", f"a body '{tip_name}' (the tool tip) in MuJoCo's model")
        self.data = mujoco.MjData(m)
        self._jacp = np.zeros((3, m.nv))
        self._last = [None]  # the binding (bind) whose mj_step1 MjData holds, if any
        self._bad = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                           mujoco.mjtWarning.mjWARN_BADQACC))

    def _put(self, q, v) -> None:
        d = self.data
        if self._identity:
            d.qpos[:] = q
            d.qvel[:] = v
        else:
            d.qpos[self._qadr] = q
            d.qvel[self._dadr] = v

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        """MuJoCo's data reset (warm starts, forces, time cleared), then the state (q, q̇)."""
        self._last[0] = None
        self._mj.mj_resetData(self.model, self.data)
        self._put(q, v)
        self._mj.mj_forward(self.model, self.data)

    def tip_state(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The ``tool_tip`` body's position (m) and linear velocity (m/s), world frame, from
        MuJoCo's kinematics at (q, q̇): ``mj_kinematics``, ``mj_comPos``, ``mj_jacBody``."""
        mj, m, d = self._mj, self.model, self.data
        self._last[0] = None
        self._put(q, v)
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        mj.mj_jacBody(m, d, self._jacp, None, self.tip_body)
        return d.xpos[self.tip_body].copy(), self._jacp @ d.qvel

    def bind(self, q: np.ndarray, v: np.ndarray, dt: float, max_speed: float) -> tuple[Callable, Callable]:
        """The fast path (the same arithmetic as :meth:`tip_state` then :meth:`step`): ``tip_state()``
        copies (q, q̇) into MuJoCo and runs ``mj_step1`` (position and velocity stages) and
        ``mj_jacBody``; ``advance(tau)`` runs ``mj_step2`` (forces, q̈, Euler) from there, so the
        kinematics are computed once per step, and copies the new state back with the divergence
        check. MuJoCo's arrays are held as views; the copies are compiled kernels. An ``advance``
        not preceded by this binding's ``tip_state`` (another loop's or a method call came between)
        runs ``mj_step1`` itself. With MuJoCo's
        DOFs in another order than Pinocchio's: :func:`protocol_closures`."""
        if not self._identity:
            return protocol_closures(self, q, v, dt, max_speed)
        mj, m, d = self._mj, self.model, self.data
        m.opt.timestep = float(dt)
        qpos, qvel, qfrc, warn = d.qpos, d.qvel, d.qfrc_applied, d.warning.number
        xpos, jacp, body, bad = d.xpos[self.tip_body], self._jacp, self.tip_body, np.array(self._bad)
        step1, step2, jac_body = mj.mj_step1, mj.mj_step2, mj.mj_jacBody
        last, token = self._last, object()  # who ran mj_step1 last: this binding, another, or a method

        def tip_state():
            _mj_put(qpos, qvel, q, v)
            step1(m, d)
            jac_body(m, d, jacp, None, body)
            last[0] = token
            return xpos, jacp @ qvel

        def advance(tau):
            if last[0] is not token:  # no tip_state of this binding since the last step (or another ran)
                _mj_put(qpos, qvel, q, v)
                step1(m, d)
            last[0] = None
            _mj_force(qfrc, tau, warn, bad)
            step2(m, d)
            return _mj_take(q, v, qpos, qvel, warn, bad, max_speed)

        return tip_state, advance

    def step(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One ``mj_step`` of ``dt`` (s) from (q, q̇) under τ (N·m) as ``qfrc_applied``; q, v updated
        in place and returned.

        MuJoCo answers a NaN, infinite or huge (> 1e10) q̈, q̇ or q by resetting its data to the
        model's qpos0 with only a warning (docs/quirks.md): the step then returns q, q̇ = NaN, so
        that the loop stops as diverged instead of running on from the reset state."""
        m, d = self.model, self.data
        self._last[0] = None
        warn = d.warning
        for w in self._bad:
            warn[w].number = 0
        if m.opt.timestep != dt:
            m.opt.timestep = dt
        self._put(q, v)
        if self._identity:
            d.qfrc_applied[:] = tau
        else:
            d.qfrc_applied[self._dadr] = tau
        self._mj.mj_step(m, d)
        if any(warn[w].number for w in self._bad):  # mj_checkPos/Vel/Acc reset the data to qpos0
            q[:] = np.nan
            v[:] = np.nan
            return q, v
        if self._identity:
            q[:] = d.qpos
            v[:] = d.qvel
        else:
            q[:] = d.qpos[self._qadr]
            v[:] = d.qvel[self._dadr]
        return q, v
