"""Fuzzing: mutated configs and URDFs give a valid run or an RfcError naming what is wrong.

Never a traceback of another kind, never a hang. CI runs a bounded, derandomized
number of examples; a longer, random run (docs/reliability.md):

    RFC_FUZZ_EXAMPLES=2000 RFC_FUZZ_RANDOM=1 .venv/bin/python -m pytest tests/test_fuzz.py -q
"""

from __future__ import annotations

import copy
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, note, settings
from hypothesis import strategies as st

from rfc import config as rconfig
from rfc.errors import ConfigError, RfcError
from rfc.experiments import paper_config, simulate
from rfc.robot import RobotModel

ROOT = Path(__file__).resolve().parents[1]
SCARA = (ROOT / "urdf" / "scara_tool.urdf").read_text()
EXAMPLES = int(os.environ.get("RFC_FUZZ_EXAMPLES", "60"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("RFC_FUZZ_RANDOM"),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much], database=None)

BASE = {k: v for k, v in paper_config().items() if not k.startswith("_")}


def _leaves(d: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict) and k != "paper":
            out += _leaves(v, prefix + k + ".")
        else:
            out.append(prefix + k)
    return out


def _tables(d: dict, prefix: str = "") -> list[str]:
    out = [prefix.rstrip(".")]
    for k, v in d.items():
        if isinstance(v, dict) and k != "paper":
            out += _tables(v, prefix + k + ".")
    return out


LEAVES = _leaves(BASE)
TABLES = _tables(BASE)
SCHEMA_KEYS = set(_leaves(rconfig.SCHEMA)) | set(t for t in _tables(rconfig.SCHEMA) if t)

# TOML-representable values only: a config comes from a TOML file
NUMBERS = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, 5e-324, 0.0, -0.0, -1.0, 1.0,
                           0.5, 2.0, 7, 0, -3, 2**62, -2**62, 10**30])
SCALARS = st.one_of(NUMBERS, st.booleans(), st.sampled_from(["", "x", "nan", "1.0", "scara_tool.urdf"]),
                    st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**63, 2**63 - 1))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                        st.dictionaries(st.sampled_from(["a", "x", "k_p"]), inner,
                                                                        max_size=2)), max_leaves=8)


def _get(d, dotted):
    for k in dotted.split(".")[:-1]:
        d = d[k]
    return d, dotted.split(".")[-1]


@st.composite
def mutation(draw):
    kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "extra", "resize", "scale"]))
    if kind == "extra":
        return kind, draw(st.sampled_from(TABLES)), draw(st.sampled_from(["zz", "K_S", "kp", "urdf2"])), \
            draw(VALUES)
    return kind, draw(st.sampled_from(LEAVES)), None, draw(VALUES)


def apply(cfg: dict, mut) -> str:
    kind, key, extra, value = mut
    if kind == "extra":
        table = cfg
        for k in filter(None, key.split(".")):
            table = table.setdefault(k, {}) if isinstance(table, dict) else table
        if not isinstance(table, dict):
            return key
        table[extra] = value
        return (key + "." + extra).lstrip(".")
    try:
        parent, last = _get(cfg, key)
    except (KeyError, TypeError):
        return key
    if not isinstance(parent, dict):
        return key
    if kind == "delete":
        parent.pop(last, None)
    elif kind == "resize":  # an array of the wrong length, or empty
        old = parent.get(last)
        if isinstance(old, list):
            parent[last] = [] if not old or len(old) % 2 else old + old[:1]
        else:
            parent[last] = []
    elif kind == "scale":  # a huge or tiny number of the right type
        old = parent.get(last)
        f = value if isinstance(value, (int, float)) and not isinstance(value, bool) else 1e300
        if isinstance(old, bool) or not isinstance(old, (int, float, list)):
            parent[last] = f
        elif isinstance(old, list):
            parent[last] = [x * f if isinstance(x, (int, float)) and not isinstance(x, bool) else x for x in old]
        else:
            try:
                parent[last] = type(old)(old * f) if math.isfinite(old * f) else old * f
            except (OverflowError, ValueError):
                parent[last] = f
    else:
        parent[last] = value
    return key


def _names_key(exc: ConfigError, mutated: list[str]) -> bool:
    key = exc.key
    if not isinstance(key, str) or not key or key not in str(exc):
        return False
    return key in SCHEMA_KEYS or any(key == m or key.startswith(m + ".") or m.startswith(key) for m in mutated)


@SETTINGS
@given(muts=st.lists(mutation(), min_size=1, max_size=3))
def test_mutated_configs_run_or_name_the_key(muts):
    cfg = copy.deepcopy(BASE)
    mutated = [apply(cfg, m) for m in muts]
    note(f"mutated {mutated}")
    try:
        valid = rconfig.validate(cfg)
    except ConfigError as exc:
        event("refused by the config layer")
        assert _names_key(exc, mutated), f"{exc!r} does not name a key (mutated {mutated})"
        return
    valid["_source"] = str(ROOT / "rfc" / "experiments" / "paper.toml")
    try:
        result, summary = simulate(valid, duration=0.01)
    except ConfigError as exc:
        event("refused when built")
        assert _names_key(exc, mutated), f"{exc!r} does not name a key (mutated {mutated})"
        return
    except RfcError as exc:
        event(f"refused when built: {type(exc).__name__}")
        assert str(exc), "an RfcError without a message"
        return
    event("ran, stopped early" if summary["diverged"] else "ran")
    # a valid run: its summary is complete and says whether it stopped early
    assert summary["steps"] <= 10 and isinstance(summary["diverged"], bool)
    assert set(summary["preconditions"]) == {f"P{i}" for i in range(6)}
    if not summary["diverged"]:
        assert summary["no_nan"] and summary["steps"] == 10


def test_the_fuzzer_reaches_valid_runs_and_errors():
    """The mutation space holds both outcomes (a fuzzer that only ever errs would test nothing)."""
    cfg = copy.deepcopy(BASE)
    apply(cfg, ("scale", "gains.K_s", None, 2.0))
    assert simulate(rconfig.validate(cfg) | {"_source": ""}, duration=0.01)[1]["steps"] == 10
    cfg = copy.deepcopy(BASE)
    apply(cfg, ("replace", "gains.K_s", None, math.nan))
    with pytest.raises(ConfigError, match="gains.K_s"):
        rconfig.validate(cfg)


# ------------------------------------------------------------------------------ URDFs
ELEMENT_WORDS = re.compile(r"link|joint|inertia|mass|robot|XML|limit|origin|axis|element|root|parent|child",
                           re.I)


@st.composite
def urdf_mutation(draw):
    from lxml import etree

    root = etree.fromstring(SCARA.encode())
    kind = draw(st.sampled_from(["truncate", "tag", "parent", "mass", "inertia", "jtype", "limit", "origin",
                                 "axis", "duplicate", "delete", "none"]))
    links = root.findall("link")
    joints = root.findall("joint")
    if kind == "truncate":
        n = draw(st.integers(0, len(SCARA) - 1))
        return kind, SCARA[:n]
    if kind == "tag":
        el = draw(st.sampled_from([e for e in root.iter() if isinstance(e.tag, str) and e is not root]))
        el.tag = draw(st.sampled_from(["lnk", "jont", "inertal", "mas", "robot", "link", "joint", "visual"]))
    elif kind == "parent":
        j = draw(st.sampled_from(joints))
        sub = j.find(draw(st.sampled_from(["parent", "child"])))
        if draw(st.booleans()):
            j.remove(sub)
        else:
            sub.set("link", draw(st.sampled_from(["nowhere", "", "world", "link1", "link2", "flange"])))
    elif kind == "mass":
        m = draw(st.sampled_from([e for e in root.iter("mass")]))
        m.set("value", draw(st.sampled_from(["0", "-1", "-1e-9", "nan", "inf", "abc", "", "1e300", "1e-300"])))
    elif kind == "inertia":
        el = draw(st.sampled_from([e for e in root.iter("inertia")]))
        if draw(st.booleans()):
            for a in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                el.set(a, "0")
        else:
            el.set(draw(st.sampled_from(["ixx", "iyy", "izz", "ixy"])),
                   draw(st.sampled_from(["0", "-1", "nan", "x", "1e300", "-0.03", "1"])))
    elif kind == "jtype":
        j = draw(st.sampled_from(joints))
        j.set("type", draw(st.sampled_from(["hinge", "", "REVOLUTE", "revolute", "continuous", "prismatic",
                                            "fixed", "floating", "planar", "spherical"])))
    elif kind == "limit":
        lim = draw(st.sampled_from([e for e in root.iter("limit")]))
        if draw(st.booleans()):
            lim.getparent().remove(lim)
        else:
            lim.set(draw(st.sampled_from(["lower", "upper", "effort", "velocity"])),
                    draw(st.sampled_from(["-1", "nan", "x", "1e300", "0", "-5"])))
    elif kind == "origin":
        o = draw(st.sampled_from([e for e in root.iter("origin")]))
        o.set(draw(st.sampled_from(["xyz", "rpy"])), draw(st.sampled_from(["1 2", "a b c", "nan 0 0", "",
                                                                          "1e300 0 0", "0 0 0 0"])))
    elif kind == "axis":
        a = draw(st.sampled_from([e for e in root.iter("axis")]))
        a.set("xyz", draw(st.sampled_from(["0 0 0", "nan 0 1", "1", "0 0 -1"])))
    elif kind == "duplicate":
        el = draw(st.sampled_from(links + joints))
        root.append(copy.deepcopy(el))
    elif kind == "delete":
        el = draw(st.sampled_from(links + joints))
        root.remove(el)
    return kind, etree.tostring(root, encoding="unicode")


@SETTINGS
@given(mut=urdf_mutation())
def test_mutated_urdfs_load_or_name_the_element(mut):
    kind, xml = mut
    note(f"mutation {kind}")
    try:
        robot = RobotModel.from_urdf(xml, "flange")
    except RfcError as exc:
        msg = str(exc)
        event(f"{kind}: refused")
        assert ELEMENT_WORDS.search(msg), f"{kind}: {msg!r} names no URDF element"
        return
    event(f"{kind}: loaded")
    # it loaded: then it is a usable model
    q = np.zeros(robot.nq) if robot.nq == robot.nv else __import__("pinocchio").neutral(robot.model)
    M = robot.mass_matrix(q)
    assert np.all(np.isfinite(M)) and np.linalg.eigvalsh(M).min() > 0, kind
    assert all(float(i.mass) >= 0 for i in robot.model.inertias), kind
    assert np.all(np.isfinite(robot.kinematics(q)[0])), kind


@pytest.mark.parametrize("old,new,words", [
    ('<mass value="2.0"/>', '<mass value="0"/>', ["link2", "mass"]),
    ('<mass value="2.0"/>', '<mass value="-2.0"/>', ["link2", "negative"]),
    ('<mass value="2.0"/>', '<mass value="nan"/>', ["link2", "mass"]),
    ('izz="0.0234167"', 'izz="-0.0234167"', ["link2", "positive definite"]),
    ('ixx="0.00086667" ixy="0" ixz="0" iyy="0.0230833" iyz="0" izz="0.0234167"',
     'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"', ["link2", "inertia"]),
    ('ixx="0.00086667"', 'ixx="0.1"', ["link2", "triangle"]),
    ('name="joint2" type="revolute"', 'name="joint2" type="hinge"', ["joint2", "hinge", "revolute"]),
    ('<parent link="link1"/>', '<parent link="linkX"/>', ["linkX", "joint2"]),
    ('<axis xyz="0 0 1"/>\n    <limit lower="-2.5"', '<axis xyz="0 0 0"/>\n    <limit lower="-2.5"',
     ["joint2", "axis"]),
    ('<parent link="world"/>', '<parent link="link1"/>', ["loop", "base_joint", "joint1"]),
    ('<child link="flange"/>', '<child link="link2"/>', ["link2", "child of two joints"]),
])
def test_each_urdf_defect_names_its_element(old, new, words):
    from rfc.errors import URDFError

    assert old in SCARA
    with pytest.raises(URDFError) as info:
        RobotModel.from_urdf(SCARA.replace(old, new, 1), "flange")
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_a_truncated_urdf_says_where():
    from rfc.errors import URDFError

    with pytest.raises(URDFError, match=r"not well-formed XML.*line \d+"):
        RobotModel.from_urdf(SCARA[: len(SCARA) // 2], "flange")


def test_a_massless_moving_body_is_refused():
    from rfc.errors import URDFError

    no_inertial = re.sub(r"<inertial>.*?</inertial>", "", SCARA, flags=re.S)
    with pytest.raises(URDFError, match="joints 'joint1', 'joint2' moves no mass"):
        RobotModel.from_urdf(no_inertial, "flange")
