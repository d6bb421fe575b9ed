"""docs/config.md stays in step with rfc.config.SCHEMA, and what it says is what the config layer does.

The checks on defaults, "required" and "auto" read the committed Markdown as a user
would and compare it with rfc.config.loads / validate, not with the code that wrote it.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest

from rfc import config, config_doc
from rfc.config import Field
from rfc.config_doc import DOCS, REGENERATE, Doc, render, stale, undocumented
from rfc.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

# Every required key and nothing else that matters: the smallest config that validates.
# A new required key in the schema makes test_minimal_config_loads fail: add it here.
MINIMAL_TOML = """
[robot]
urdf = "scara_tool.urdf"
plane_height = 0.4
[tool]
true_offset = [0.10, 0.02, 0.0]
nominal_offset = [0.07, 0.0, 0.0]
[camera.true]
target = [0.30, 0.42]
height = 1.1
[camera.nominal]
target = [0.33, 0.38]
height = 1.3
[regions]
x_E = [3.12, 1.57]
a = [1.8, 3.3]
xb_plus = [4.74, 4.54]
xb_minus = [1.50, -1.40]
[cartesian]
centre = [0.45, 0.24, 0.40]
half_width = [0.06, 0.06, 1.0]
[trajectory]
centre = [3.12, 1.57]
radius = 0.7
omega = 0.4
[gains]
alpha_r = 0.7
[start]
q = [-0.95, 1.85]
"""
MINIMAL = tomllib.loads(MINIMAL_TOML)

DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "config.md"  # the committed file

COLUMNS = ["key", "type", "unit", "default", "allowed values", "design can fill it", "meaning"]


def _documented() -> dict[str, dict[str, str]]:
    """The rows of the committed docs/config.md, by key: {column: cell text}."""
    rows = {}
    for line in DOC_PATH.read_text(encoding="utf-8").splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        assert len(cells) == len(COLUMNS), line
        row = dict(zip(COLUMNS, cells))
        rows[row["key"].strip("`")] = row
    assert rows, f"no key rows found in {DOC_PATH}"
    return rows


def _get(d: dict, dotted: str):
    for k in dotted.split("."):
        d = d[k]
    return d


def _has(d: dict, dotted: str) -> bool:
    try:
        _get(d, dotted)
        return True
    except (KeyError, TypeError):
        return False


def _set(d: dict, dotted: str, value) -> dict:
    d = copy.deepcopy(d)
    *tables, last = dotted.split(".")
    node = d
    for k in tables:
        node = node.setdefault(k, {})
    node[last] = value
    return d


def _drop(d: dict, dotted: str) -> dict:
    d = copy.deepcopy(d)
    *tables, last = dotted.split(".")
    _get(d, ".".join(tables)).pop(last) if tables else d.pop(last)
    return d


# ------------------------------------------------------------------- (a) the file is what render() makes

def test_committed_doc_is_generated_from_the_schema():
    assert DOC_PATH.exists(), f"{DOC_PATH} is missing: run `{REGENERATE}`"
    assert DOC_PATH.read_text(encoding="utf-8") == render(), (
        f"docs/config.md is out of step with rfc/config.py or rfc/config_doc.py: run `{REGENERATE}` and commit it")


def test_check_flag_agrees():
    assert config_doc.main(["--check"]) == 0


# ------------------------------------------------------------------- (b) every key has a unit and a meaning

def test_every_schema_key_has_a_unit_and_a_meaning():
    missing = undocumented()
    assert not missing, ("config keys without a unit and a meaning: " + ", ".join(missing)
                         + f". Add one `\"key\": Doc(unit, meaning)` line each to DOCS in rfc/config_doc.py, "
                           f"then run `{REGENERATE}`")
    empty = [k for k, d in DOCS.items() if not d.unit.strip() or not d.meaning.strip()]
    assert not empty, "DOCS entries with an empty unit or meaning: " + ", ".join(empty)


def test_no_stale_entries():
    gone = stale()
    assert not gone, ("DOCS in rfc/config_doc.py documents keys the schema no longer has: " + ", ".join(gone)
                      + f". Remove them, then run `{REGENERATE}`")


def test_every_schema_key_is_a_row_or_the_free_form_table():
    rows = _documented()
    for key, spec in config_doc.fields():
        if spec.kind == "table":
            assert f"## `[{key}]`" in DOC_PATH.read_text(encoding="utf-8"), key
        else:
            assert key in rows, key


def test_a_key_added_later_renders_and_is_named():
    schema = copy.deepcopy(config.SCHEMA)
    schema["gains"]["k_new"] = Field("float", 2.0, "a finite number")
    schema["widget"] = {"size": Field("some_new_kind", 1)}
    text = render(schema)  # no crash
    assert "`gains.k_new`" in text and "`widget.size`" in text and "undocumented" in text
    assert undocumented(schema) == ["gains.k_new", "widget.size"]
    assert stale(docs={**DOCS, "gains.k_old": Doc("1", "gone")}) == ["gains.k_old"]


# ------------------------------------------------------------------- (c) documented defaults are what loads fills in

def test_minimal_config_loads():
    try:
        config.loads(MINIMAL_TOML)
    except ConfigError as exc:
        pytest.fail(f"MINIMAL_TOML in this test no longer validates (a new required key?): {exc}")


def test_documented_defaults_are_the_ones_filled_in():
    cfg = config.loads(MINIMAL_TOML)
    checked = []
    for key, row in _documented().items():
        if row["default"] == "required" or _has(MINIMAL, key):
            continue
        if row["default"] == "absent":  # an optional key: unset unless written
            assert _get(cfg, key) is None, f"{key}: docs/config.md says absent, loads fills {_get(cfg, key)!r}"
            continue
        documented = tomllib.loads("v = " + row["default"].strip("`"))["v"]
        assert _get(cfg, key) == documented, f"{key}: docs/config.md says {row['default']}, loads fills {_get(cfg, key)!r}"
        assert type(_get(cfg, key)) is type(documented) or isinstance(documented, (int, float)), key
        checked.append(key)
    for key in ("sim.dt", "sim.jacobian_tol", "cartesian.constrain", "gains.K_s", "camera.nominal.tilt_axis",
                "camera.sensor.velocity", "regions.n_E", "start.qd", "adaptation.projection"):
        assert key in checked, f"{key} has no documented default to check"


def test_documented_required_keys_are_required():
    rows = _documented()
    required = [k for k, r in rows.items() if r["default"] == "required"]
    assert "trajectory.omega" in required and "start.q" not in required  # start.q defaults to "auto"
    for key in required:
        assert _has(MINIMAL, key), f"{key} is documented as required but MINIMAL_TOML does not set it"
        with pytest.raises(ConfigError, match="required") as e:
            config.validate(_drop(MINIMAL, key))
        assert e.value.key == key


def test_the_example_error_in_the_header_is_a_real_one():
    with pytest.raises(ConfigError) as e:
        config.validate(_set(MINIMAL, "gains.k_p", -1.0))
    assert f"    {e.value}\n" in DOC_PATH.read_text(encoding="utf-8")


# ------------------------------------------------------------------- (d) "design can fill it" means "auto" is accepted

def test_keys_the_design_can_fill_accept_auto():
    rows = _documented()
    yes = [k for k, r in rows.items() if r["design can fill it"] == "yes"]
    assert "cartesian.centre" in yes
    for key in yes:
        cfg = config.validate(_set(MINIMAL, key, "auto"))
        assert _get(cfg, key) == "auto", key


def test_keys_the_design_cannot_fill_refuse_auto():
    rows = _documented()
    # a string key takes "auto" as its literal value (a frame or file named auto), so only the others
    no = [k for k, r in rows.items() if r["design can fill it"] == "no" and r["type"] != "string"]
    for key in ("gains.k_p", "sim.dt", "tool.nominal_offset", "gains.k_T", "cartesian.half_width"):
        assert key in no, key
    for key in no:
        with pytest.raises(ConfigError) as e:
            config.validate(_set(MINIMAL, key, "auto"))
        assert e.value.key == key, f"{key} = \"auto\" was refused for {e.value.key}"


# ------------------------------------------------------------------- writing

def test_write_is_atomic_and_leaves_no_temporary(tmp_path: Path):
    target = tmp_path / "config.md"
    target.write_text("old")
    config_doc.write(target, "new text\n")
    assert target.read_text() == "new text\n"
    assert [p.name for p in tmp_path.iterdir()] == ["config.md"]
