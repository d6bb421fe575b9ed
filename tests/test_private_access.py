"""Issue #15: no module reads another's private attributes (the sensor's ``_C``/``_st``/``_buf``, the robot's
``_data``/``_oMf_flange`` were read across modules before).

The check walks every module of the package and lists each ``obj._name`` (a single leading underscore) whose
``obj`` is not ``self``/``cls``, not a module or name the file imports (package-internal helpers shared by
underscore name, such as the njit kernels' ``_law._rate_factor``), and not a class of the same file. Each such access
that remains must be on an object of the same module (or a third party's, with the reason) and is listed below:
a new one fails the test until it is removed or justified here."""

import ast
from pathlib import Path

import rfc

ROOT = Path(rfc.__file__).parent

#: (file relative to rfc/, the access as written): why it is not another module's private state
ALLOWED = {
    ("cli.py", "args._target"): "argparse namespace that cli.py itself fills",
    ("compiled.py", "val._ftype"): "compiled.py's own _CFunction (numba's typeof hook for it)",
    ("experiments/__init__.py", "obj._cache._cache_file._load_index"):
        "numba has no public API telling whether a kernel's on-disk cache exists (docs/quirks.md)",
    ("experiments/__init__.py", "obj._cache._cache_file"): "the same numba read",
    ("experiments/__init__.py", "obj._cache"): "the same numba read",
    ("law.py", "out._getvalue"): "numba's struct proxy in rfc.law.block's intrinsic: numba's own way to return the "
                                "array struct it built (make_array(...)(context, builder) then _getvalue())",
    ("native/__init__.py", "plant._check"): "rfc.native's own NativeModel",
    ("native/__init__.py", "model._check"): "rfc.native's own NativeModel",
    ("native/__init__.py", "plant._lib"): "rfc.native's own NativeModel",
    ("native/__init__.py", "plant._frame"): "rfc.native's own NativeModel",
    ("native/__init__.py", "known._frame"): "rfc.native's own NativeModel",
    ("native/__init__.py", "model._lib"): "rfc.native's own NativeModel",
    ("sensor.py", "s._rng"): "sensor.py's own Sensor, reseeded by its MarkerSensor",
    ("trajectory.py", "obj._vectorised"): "trajectory.py's own pattern/markers classes",
}


def private_reads() -> set[tuple[str, str]]:
    found = set()
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text())
        imported, classes = set(), set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                imported |= {(a.asname or a.name).split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                imported |= {a.asname or a.name for a in node.names}
            elif isinstance(node, ast.ClassDef):
                classes.add(node.name)
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
                continue
            v = node.value
            if isinstance(v, ast.Name) and (v.id in ("self", "cls") or v.id in imported or v.id in classes):
                continue
            if isinstance(v, ast.Call) and ast.unparse(v) == "type(self)":
                continue
            found.add((path.relative_to(ROOT).as_posix(), ast.unparse(node)))
    return found


def test_no_module_reads_another_modules_private_state():
    extra = private_reads() - set(ALLOWED)
    assert not extra, f"private attributes read on another object: {sorted(extra)}"


def test_the_check_finds_a_private_read(tmp_path, monkeypatch):
    """The walker does flag what issue #15 removed (simulation.py reading the sensor's ``_C``)."""
    pkg = tmp_path / "rfc"
    pkg.mkdir()
    (pkg / "simulation.py").write_text("def f(sensor):\n    return sensor._C + sensor.public\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", pkg)
    assert private_reads() == {("simulation.py", "sensor._C")}


def test_every_allowed_entry_is_still_there():
    """An allowance whose access was removed is dropped from the list, so the list stays the truth."""
    assert set(ALLOWED) <= private_reads()
