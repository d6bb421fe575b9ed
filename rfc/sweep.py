"""Sweeps: one base experiment, many configs, one table (``rfc sweep``).

A sweep file (TOML, ``docs/sweeps.md``) names a base config, grids over config keys
(``[axes]``), random draws of config keys (``[distributions]``, reproducible from
``seed``) and ``[overrides]`` applied to every run. :func:`plan` turns it into runs,
each a validated config keyed by :func:`run_key` (a hash of the resolved config and
the rfc version). :func:`run_one` is the run function: a pure function of one config
that returns one flat row and never raises. :func:`run_sweep` runs the runs that are
not finished yet on a local process pool, a Dask ``LocalCluster`` or a running Dask
scheduler, and writes each batch of finished rows as a new Parquet part; it never
rewrites a finished part, so an interrupted sweep rerun with the same command does only
what is left.

Folder layout (``DIR`` is ``--out``)::

    DIR/sweep.toml            the sweep file as given
    DIR/base.toml             the base config it resolved to (defaults filled in)
    DIR/plan.json             every run's key, index and swept values
    DIR/parts/part-NNNNNN.parquet   finished rows, one file per batch (never rewritten)
    DIR/table.parquet         all rows of the plan in one file (rebuilt from parts/)
    DIR/figures/*.png         success map, success rate per swept key
    DIR/logs/<key>/           full run folders of the runs asked for (--keep-logs)
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import socket
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

import numpy as np

from . import __version__
from . import config as _config
from .errors import ConfigError, InfeasibleError, RfcError
from .outcome import OUTCOMES as RUN_OUTCOMES

__all__ = ["SweepSpec", "Run", "load_spec", "loads_spec", "plan", "run_key", "run_one", "outcome_of",
           "run_sweep", "status", "read_table", "KEEP_LOGS", "OUTCOMES", "VOLATILE_COLUMNS"]

SPEC_KEYS = ("name", "description", "base", "seed", "draws", "success", "axes", "distributions", "overrides", "links")
DISTRIBUTIONS = {
    "choice": "choice = [v1, v2, ...] (a non-empty list)",
    "uniform": "uniform = [low, high] (finite, low <= high)",
    "loguniform": "loguniform = [low, high] (0 < low <= high)",
    "normal": "normal = [mean, std] (std >= 0)",
    "randint": "randint = [low, high] (integers, low <= high, both included)",
    "intervals": "intervals = [[low, high], ...] (uniform over the union, each low <= high, finite)",
    "about_nominal": ("about_nominal = { scale = [low, high], rotate_deg = [low, high], axis = \"flange_z\", "
                      "pivot = \"tip\" } (tool.true_markers only: drawn as a whole from tool.nominal_markers)"),
}
#: list-valued keys an ``about_nominal`` draw can set, and the config key of the nominal each is drawn about
ABOUT_NOMINAL_KEYS = {"tool.true_markers": "tool.nominal_markers"}
ABOUT_NOMINAL_AXES = ("flange_x", "flange_y", "flange_z")
ABOUT_NOMINAL_PIVOTS = ("tip",)
#: outcome of a run; "failed" is a run that raised (status "failed")
OUTCOMES = (*RUN_OUTCOMES, "not_tracked", "infeasible", "skipped", "failed")  # rfc.outcome's six; not_tracked for
# summaries without one; skipped: a draw whose start cannot be realised (start_skip_reason), counted, never redrawn
KEEP_LOGS = ("failed", "all", "none")
#: columns that differ between two runs of the same config (timing, where it ran)
VOLATILE_COLUMNS = ("wall_seconds", "run_wall_s", "git_revision", "host")
TRACKED_RMS_V = 0.01
_EXPERIMENTS = Path(__file__).resolve().parent / "experiments"


# ---------------------------------------------------------------------------- the sweep file
@dataclass(frozen=True)
class Run:
    """One run of a sweep: its position in the plan, key, swept values and config."""

    index: int
    key: str
    values: dict
    config: dict


@dataclass
class SweepSpec:
    """A parsed and checked sweep file (see :func:`load_spec`)."""

    text: str
    name: str
    base: dict
    base_ref: str
    seed: int = 0
    draws: int = 1
    success: tuple = ("tracked",)
    axes: dict = field(default_factory=dict)
    distributions: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)
    description: str = ""
    links: dict = field(default_factory=dict)  # target key -> source key: the target is set to the source's value
    path: Path | None = None

    @property
    def swept(self) -> list[str]:
        """The swept config keys: axes first, then distributions (file order); an ``about_nominal`` draw is swept as
        its angle, ``KEY:rotate_deg`` (the table's number; the markers themselves are a list)."""
        return list(self.axes) + [f"{k}:rotate_deg" if "about_nominal" in d else k for k, d in self.distributions.items()]


def _schema_field(key: str, value: Any, where: str) -> tuple[list[str], int | None]:
    """(path of the config field, list index or None) of a dotted key; ConfigError if unknown."""
    parts = key.split(".")
    node: Any = _config.SCHEMA
    path: list[str] = []
    for i, part in enumerate(parts):
        if isinstance(node, dict):
            if part not in node:
                raise ConfigError(f"{where}.{key}", value, "a config key: '" + ".".join(path + [part])
                                  + "' is unknown; " + ("the config" if not path else "'" + ".".join(path) + "'")
                                  + " has " + ", ".join(sorted(node)))
            node = node[part]
            path.append(part)
            continue
        break
    else:
        i = len(parts)
    if isinstance(node, dict):
        raise ConfigError(f"{where}.{key}", value, f"a config value, not the table '{key}': one of "
                          + ", ".join(f"{key}.{k}" for k in sorted(node)))
    rest = parts[i:]
    if node.kind == "table":
        raise ConfigError(f"{where}.{key}", value, f"a key the simulation reads ('{path[0]}' is a free-form record)")
    if not rest:
        return path, None
    if len(rest) == 1 and rest[0].isdigit() and node.kind in ("floats", "floats_or_auto", "bools", "matrix", "matrix_or_auto"):
        return path, int(rest[0])
    raise ConfigError(f"{where}.{key}", value, f"'{'.'.join(path)}' then nothing, or a list index "
                      f"'.N' (for a list-valued key)")


def _set(cfg: dict, path: list[str], index: int | None, value: Any, key: str) -> None:
    node = cfg
    for part in path[:-1]:
        node = node[part]
    if index is None:
        node[path[-1]] = copy.deepcopy(value)
        return
    current = node[path[-1]]
    if not isinstance(current, list):
        raise ConfigError(key, value, f"no '.{index}': '{'.'.join(path)}' is {current!r} in the base config, not a list")
    if index >= len(current):
        raise ConfigError(key, value, f"an index below {len(current)}: '{'.'.join(path)}' has {len(current)} entries")
    current = list(current)
    current[index] = copy.deepcopy(value)
    node[path[-1]] = current


def _get(cfg: dict, path: list[str], index: int | None) -> Any:
    node = cfg
    for part in path:
        node = node[part]
    if index is not None:
        if not isinstance(node, list) or index >= len(node):
            raise ConfigError(".".join(path), node, f"a list with an entry {index}")
        node = node[index]
    return copy.deepcopy(node)


def _check_links(links: dict, tables: dict) -> None:
    """``[links]``: "target.key" = "source.key" (both config keys; the target set nowhere else, the
    source not itself a link's target)."""
    for target, source in links.items():
        where = f"links.{target}"
        _schema_field(target, source, "links")
        if not isinstance(source, str):
            raise ConfigError(where, source, "a config key as a string (\"camera.sensor.noise_std\"): the run's "
                              "value of that key is copied into this one")
        try:
            _schema_field(source, source, "links")
        except ConfigError as exc:
            raise ConfigError(where, source, "a config key to copy the value from: " + exc.allowed) from None
        for t in ("axes", "distributions", "overrides"):
            if target in tables[t]:
                raise ConfigError(where, source, f"a key set only by its link (it is also in [{t}])")
        if source in links:
            raise ConfigError(where, source, "a key that is not itself linked (no chains of links)")
        if source == target:
            raise ConfigError(where, source, "another key than the one it sets")


def _check_about_nominal(key: str, args: Any) -> None:
    """``about_nominal = { scale, rotate_deg, axis, pivot }`` (:func:`about_nominal`): ConfigError naming
    ``distributions.<key>[.<field>]``, the value and what is allowed."""
    where = f"distributions.{key}.about_nominal"
    if key not in ABOUT_NOMINAL_KEYS:
        raise ConfigError(f"distributions.{key}", {"about_nominal": args}, "about_nominal only for a key drawn as a "
                          "whole about its nominal: " + ", ".join(f"{k} (about {v})" for k, v in ABOUT_NOMINAL_KEYS.items()))
    fields = ("scale", "rotate_deg", "axis", "pivot")
    if not isinstance(args, dict) or not args or any(k not in fields for k in args):
        raise ConfigError(where, args, "a table of " + ", ".join(fields) + " (scale = [low, high], 0 < low <= high; "
                          "rotate_deg = [low, high] in [-180, 180]; axis one of " + ", ".join(ABOUT_NOMINAL_AXES)
                          + "; pivot one of " + ", ".join(ABOUT_NOMINAL_PIVOTS) + ")")
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)  # noqa: E731
    pair = lambda v: isinstance(v, list) and len(v) == 2 and all(map(num, v)) and v[0] <= v[1]  # noqa: E731
    if "scale" in args and not (pair(args["scale"]) and args["scale"][0] > 0):
        raise ConfigError(f"{where}.scale", args["scale"], "[low, high], 0 < low <= high: each coordinate of a "
                          "marker's nominal offset from the tip is multiplied by U[low, high] (1 = nominal)")
    if "rotate_deg" in args and not (pair(args["rotate_deg"]) and -180 <= args["rotate_deg"][0]
                                     and args["rotate_deg"][1] <= 180):
        raise ConfigError(f"{where}.rotate_deg", args["rotate_deg"], "[low, high] (deg), -180 <= low <= high <= 180: "
                          "the pattern is turned by U[low, high] about the axis through the pivot")
    if args.get("axis", "flange_z") not in ABOUT_NOMINAL_AXES:
        raise ConfigError(f"{where}.axis", args["axis"], "one of " + ", ".join(ABOUT_NOMINAL_AXES)
                          + " (the flange frame's axis the pattern turns about)")
    if args.get("pivot", "tip") not in ABOUT_NOMINAL_PIVOTS:
        raise ConfigError(f"{where}.pivot", args["pivot"], "one of " + ", ".join(ABOUT_NOMINAL_PIVOTS)
                          + " (marker 1 is the tool tip, tool.true_offset: the pattern turns about it)")


def _check_distribution(key: str, d: Any) -> None:
    where = f"distributions.{key}"
    allowed = "a table with one of: " + "; ".join(DISTRIBUTIONS.values())
    if not isinstance(d, dict) or len(d) != 1 or next(iter(d)) not in DISTRIBUTIONS:
        raise ConfigError(where, d, allowed)
    kind, args = next(iter(d.items()))
    if kind == "about_nominal":
        _check_about_nominal(key, args)
        return
    num = lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)  # noqa: E731
    if kind == "choice":
        ok = isinstance(args, list) and len(args) > 0
    elif kind == "intervals":
        ok = (isinstance(args, list) and len(args) > 0
              and all(isinstance(iv, list) and len(iv) == 2 and all(map(num, iv)) and iv[0] <= iv[1] for iv in args)
              and sum(iv[1] - iv[0] for iv in args) > 0)
    elif kind == "randint":
        ok = (isinstance(args, list) and len(args) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                                for x in args) and args[0] <= args[1])
    else:
        ok = isinstance(args, list) and len(args) == 2 and all(map(num, args))
        if ok and kind == "uniform":
            ok = args[0] <= args[1]
        elif ok and kind == "loguniform":
            ok = 0 < args[0] <= args[1]
        elif ok and kind == "normal":
            ok = args[1] >= 0
    if not ok:
        raise ConfigError(where, d, DISTRIBUTIONS[kind])


@dataclass(frozen=True)
class JointDraw:
    """The random part of an ``about_nominal`` draw (:func:`about_nominal`), before the run's nominal is known:
    per marker after the first, 3 scale factors (one per flange coordinate), and one angle (deg)."""

    scale: tuple  # ((s_x, s_y, s_z), ...) for markers 2..m
    rotate_deg: float
    axis: str = "flange_z"


def _rotation(axis: str, deg: float) -> np.ndarray:
    """The rotation by ``deg`` about the flange frame's ``axis`` (flange_x | flange_y | flange_z)."""
    k = ABOUT_NOMINAL_AXES.index(axis)
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = (k + 1) % 3, (k + 2) % 3
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def about_nominal(nominal, tip, draw: JointDraw) -> list[list[float]]:
    """The markers of an ``about_nominal`` draw: marker 1 the true tip ``tip`` (tool.true_offset, issue #18: marker 1
    is the tip), marker i the tip plus R (s_i ⊙ (p̂_i − p̂_1)): the nominal offset of marker i from the nominal tip
    (``nominal``, tool.nominal_markers), each coordinate scaled by its factor s_i, then turned by R (the draw's angle
    about the flange axis through the tip). Uses only the nominal markers, the tip and the draw."""
    P = np.asarray(nominal, float).reshape(-1, 3)
    S = np.asarray(draw.scale, float).reshape(-1, 3)
    if len(S) != len(P) - 1:
        raise ConfigError("tool.nominal_markers", np.asarray(nominal).tolist(), f"{len(S) + 1} markers, as the "
                          "about_nominal draw was made for (the base config's count, with the overrides)")
    R = _rotation(draw.axis, draw.rotate_deg)
    t = np.asarray(tip, float).reshape(3)
    out = [t.tolist()] + [(t + R @ (s * (p - P[0]))).tolist() for s, p in zip(S, P[1:])]
    return out


def _sample(d: dict, rng: np.random.Generator, m: int = 1):
    kind, args = next(iter(d.items()))
    if kind == "about_nominal":
        lo, hi = args.get("scale", [1.0, 1.0])
        scale = rng.uniform(lo, hi, size=(max(0, m - 1), 3))
        rot = float(rng.uniform(*args.get("rotate_deg", [0.0, 0.0])))
        return JointDraw(tuple(map(tuple, scale.tolist())), rot, args.get("axis", "flange_z"))
    if kind == "choice":
        return copy.deepcopy(args[int(rng.integers(len(args)))])
    if kind == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
    if kind == "normal":
        return float(rng.normal(args[0], args[1]))
    if kind == "intervals":  # one uniform draw mapped onto the union, by length
        lengths = np.array([hi - lo for lo, hi in args], float)
        u = float(rng.uniform(0.0, lengths.sum()))
        for (lo, hi), length in zip(args, lengths):
            if u <= length:
                return float(lo + u)
            u -= length
        return float(args[-1][1])
    return int(rng.integers(args[0], args[1] + 1))


def is_sweep_file(path: Path) -> bool:
    """True for a sweep file (a TOML file with a top-level ``base`` key), False for an experiment config."""
    try:
        return "base" in tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False


def _resolve_base(ref: Any, folder: Path | None) -> dict:
    shipped = sorted(p.stem for p in _EXPERIMENTS.glob("*.toml") if not is_sweep_file(p))
    allowed = ("a config TOML file (relative to the sweep file) or a shipped experiment: " + ", ".join(shipped))
    if not isinstance(ref, str) or not ref:
        raise ConfigError("base", ref, allowed)
    if "/" not in ref and not ref.endswith(".toml"):
        if ref not in shipped:
            raise ConfigError("base", ref, allowed)
        return _config.load(_EXPERIMENTS / f"{ref}.toml")
    p = Path(ref).expanduser()
    if not p.is_absolute() and folder is not None:
        p = folder / p
    if not p.is_file():
        raise ConfigError("base", ref, allowed + f" ('{p}' does not exist)")
    return _config.load(p)


def loads_spec(text: str, folder: Path | None = None, name: str = "sweep", path: Path | None = None) -> SweepSpec:
    """Parse and check a sweep file given as text (``base`` paths resolve against ``folder``).

    Raises :class:`ConfigError` naming the key, the value and what is allowed: an unknown
    top-level key, an unknown config key, a malformed distribution, or a run whose
    config does not validate (every run is validated here, before anything runs).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("sweep", str(path or "<string>"), f"valid TOML ({exc})") from None
    for k in data:
        if k not in SPEC_KEYS:
            raise ConfigError(k, data[k], "a sweep key: unknown; a sweep file has " + ", ".join(SPEC_KEYS))
    if "base" not in data:
        raise ConfigError("base", None, "a base config (a TOML path or a shipped experiment such as 'paper'); "
                          "it is required")
    base = _resolve_base(data["base"], folder)
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError("seed", seed, "an integer >= 0")
    tables = {}
    for t in ("axes", "distributions", "overrides", "links"):
        v = data.get(t, {})
        if not isinstance(v, dict):
            raise ConfigError(t, v, "a table of \"dotted.config.key\" = ...")
        tables[t] = v
    draws = data.get("draws", 1)
    if not isinstance(draws, int) or isinstance(draws, bool) or draws < 1:
        raise ConfigError("draws", draws, "an integer >= 1")
    if draws > 1 and not tables["distributions"]:
        raise ConfigError("draws", draws, "1 when there is no [distributions] table (every draw would be the "
                          "same config)")
    success = data.get("success", ["tracked"])
    if (not isinstance(success, list) or not success
            or any(s not in OUTCOMES or s in ("failed", "skipped") for s in success)):
        raise ConfigError("success", success, "a non-empty list of outcomes from "
                          + ", ".join(o for o in OUTCOMES if o not in ("failed", "skipped")))
    seen: dict[str, str] = {}
    for t in ("axes", "distributions", "overrides"):
        for key, value in tables[t].items():
            _schema_field(key, value, t)
            if t != "overrides" and key in seen:
                raise ConfigError(f"{t}.{key}", value, f"a key swept once (it is also in [{seen[key]}])")
            seen.setdefault(key, t)
    for key, values in tables["axes"].items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"axes.{key}", values, "a non-empty list of values")
    for key, d in tables["distributions"].items():
        _check_distribution(key, d)
    _check_links(tables["links"], tables)
    for k in ("name", "description"):
        if k in data and not isinstance(data[k], str):
            raise ConfigError(k, data[k], "a string")
    spec = SweepSpec(text=text, name=data.get("name", name), base=base, base_ref=data["base"], seed=seed,
                     draws=draws, success=tuple(success), axes=tables["axes"],
                     distributions=tables["distributions"], overrides=tables["overrides"],
                     description=data.get("description", ""), path=path, links=tables["links"])
    plan(spec)  # validate every run's config now, before anything runs
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep file (see :func:`loads_spec`)."""
    path = Path(path)
    text = _config.read_text(path, "sweep", "a readable sweep TOML file")
    return loads_spec(text, folder=path.resolve().parent, name=path.stem, path=path.resolve())


def _canonical(cfg: dict) -> str:
    return json.dumps({k: v for k, v in cfg.items() if not k.startswith("_")}, sort_keys=True,
                      separators=(",", ":"), default=str)


def run_key(cfg: dict) -> str:
    """The run's key: 16 hex digits of SHA-256 over the resolved config and the rfc version."""
    blob = json.dumps({"rfc_version": __version__, "config": json.loads(_canonical(cfg))}, sort_keys=True,
                      separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _config_for(spec: SweepSpec, values: dict, index: int) -> dict:
    """The validated config of one run. An ``about_nominal`` draw (a :class:`JointDraw` in ``values``) is resolved
    last, from the run's own nominal and tip (after the overrides and every other swept value), and ``values``
    then holds the markers it gave, with ``KEY:rotate_deg`` and ``KEY:scale`` beside them (the table's columns)."""
    cfg = copy.deepcopy(spec.base)
    joint = {}
    for t, items in (("overrides", spec.overrides), ("", values)):
        for key, value in items.items():
            if isinstance(value, JointDraw):
                joint[key] = value
                continue
            path, idx = _schema_field(key, value, t or "axes")
            _set(cfg, path, idx, value, key)
    for key, draw in joint.items():
        nominal = _get(cfg, *_schema_field(ABOUT_NOMINAL_KEYS[key], None, "distributions"))
        markers = about_nominal(nominal, cfg["tool"]["true_offset"], draw)
        _set(cfg, *_schema_field(key, markers, "distributions"), markers, key)
        values[key] = markers
        values[f"{key}:rotate_deg"] = draw.rotate_deg
        values[f"{key}:scale"] = [list(s) for s in draw.scale]
    for target, src in spec.links.items():  # [links]: declared = drawn, visibly (docs/sweeps.md)
        value = _get(cfg, *_schema_field(src, src, f"links.{target}"))
        _set(cfg, *_schema_field(target, src, "links"), value, target)
    source = cfg.get("_source", "")
    try:
        out = _config.validate({k: v for k, v in cfg.items() if not k.startswith("_")})
    except ConfigError as exc:
        raise ConfigError(exc.key, exc.value, f"{exc.allowed} (run {index} of the sweep, with "
                          + ", ".join(f"{k} = {v!r}" for k, v in values.items()) + ")") from None
    out["_source"] = source
    return out


def _nominal_count(spec: SweepSpec, key: str) -> int:
    """How many markers an ``about_nominal`` draw of ``key`` makes: the base config's nominal count, with the
    overrides (so every draw uses the same random numbers at every grid point)."""
    nkey = ABOUT_NOMINAL_KEYS[key]
    nominal = spec.overrides.get(nkey, _get(spec.base, *_schema_field(nkey, None, "distributions")))
    if not isinstance(nominal, list) or len(nominal) < 2:
        raise ConfigError(f"distributions.{key}", spec.distributions[key], f"a base config with {nkey} of at least "
                          f"2 markers to draw about (it has {nominal!r})")
    return len(nominal)


def plan(spec: SweepSpec) -> list[Run]:
    """Every run of the sweep, in order: each grid point of ``[axes]`` × each draw.

    Draw ``d`` samples the distributions (in file order) from
    ``numpy.random.default_rng([seed, d])``, so it is the same random point at every
    grid point (common random numbers) and does not depend on the grid's size. Runs
    whose config repeats an earlier run's (same key) are run once.
    """
    axes = list(spec.axes.items())
    grid = list(itertools.product(*[v for _, v in axes])) if axes else [()]
    draws = []
    counts = {k: _nominal_count(spec, k) for k, dist in spec.distributions.items() if "about_nominal" in dist}
    for d in range(spec.draws):
        rng = np.random.default_rng([spec.seed, d])
        draws.append({k: _sample(dist, rng, counts.get(k, 1)) for k, dist in spec.distributions.items()})
    runs: list[Run] = []
    keys: set[str] = set()
    index = 0
    for point in grid:
        for drawn in draws:
            values = {k: v for (k, _), v in zip(axes, point)}
            values.update(drawn)
            cfg = _config_for(spec, values, index)
            key = run_key(cfg)
            if key not in keys:
                keys.add(key)
                runs.append(Run(index, key, values, cfg))
            index += 1
    return runs


# ---------------------------------------------------------------------------- one run
def outcome_of(summary: dict) -> str:
    """tracked | not_tracked | never_entered | diverged, from a run's summary.

    ``summary["outcome"]`` when the summary has one; else diverged if it diverged,
    tracked if the RMS image error over the last period is <= its ``tracked_rms`` (rfc.outcome.tracked_rms:
    min(0.01 V x the image scale, 0.25 x the trajectory's extent); 0.01 V for an old summary without it),
    never_entered if
    the tip never entered the view, not_tracked otherwise.
    """
    if summary.get("outcome"):
        return str(summary["outcome"])
    if summary.get("diverged"):
        return "diverged"
    rms = summary.get("rms_error_last_period")
    if rms is not None and rms <= summary.get("tracked_rms", TRACKED_RMS_V):  # in the summary's own unit
        return "tracked"
    if summary.get("entered_view_s") is None:
        return "never_entered"
    return "not_tracked"


def _cell(v):
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=str)
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = _cell(v)
    return out


def _values_row(values: dict) -> dict:
    return {k: _cell(v) for k, v in values.items()}


#: the skip check resolves a one-point draw with its compiled trajectory (the pre-flight's design key); False: with
#: none (its own key, the design computed twice a draw: scripts/overhead.py --ab --before sweep19d)
SKIP_SHARES_DESIGN = True


def start_skip_reason(cfg: dict) -> tuple[str | None, np.ndarray | None]:
    """(why this draw's designed start cannot be realised, or None; the true tip at the start (m), or None).

    Only for ``start.q = "auto"`` (a start given by hand is run as given). A draw is
    skipped (issue #16) when exactly that start (side, distance, elbow) is out of the
    arm's reach (:class:`rfc.design.StartUnreachable`) or when the true tool tip there
    is already inside the TRUE camera's view, so the run would not test the reach into
    the view. The sweep may look at the truth to classify a draw; the design and the
    controller never do. Skipped draws are counted (outcome ``skipped``), never redrawn.
    """
    if cfg["start"]["q"] != "auto":
        return None, None
    from . import design
    from .setup import _design_proxy, known_arm, make_camera, trajectory_of

    known = known_arm(cfg)
    # m > 1 markers (issue #18): the design's one-point proxy of the pattern, as rfc.setup.build designs it; one
    # point: the compiled trajectory, as the pre-flight resolves it, so that both find the same design under one
    # key (rfc.cache; the pre-flight's resolve is then the skip check's, once a draw: issue #19, sweep19d)
    traj = trajectory_of(cfg, known)
    proxy = _design_proxy(traj) if len(cfg["tool"]["true_markers"]) > 1 else (traj if SKIP_SHARES_DESIGN else None)
    try:
        rcfg, _ = design.resolve(cfg, known, make_camera, proxy)
    except design.StartUnreachable as exc:
        return f"start out of reach: {exc.allowed}", None
    h = rcfg["robot"]["plane_height"]
    tip = design.tip_position(known, np.array(rcfg["start"]["q"], float), cfg["tool"]["true_offset"])
    x = make_camera(cfg["camera"]["true"], h, "camera.true").measure(tip)
    if x is not None:
        return (f"the true tip starts inside the true view (at {np.round(x, 3).tolist()} on the sensor, "
                f"{cfg['start']['outside_m']:.3g} m outside the nominal view): the reach into the view is not "
                "tested"), tip
    return None, tip


def _execute(cfg: dict, values: dict | None = None, keep_log: str = "none"):
    """(row, result or None, summary or None): the work of :func:`run_one`, plus the
    :class:`rfc.simulation.Result` when ``keep_log`` asks for this run's log."""
    from .experiments import simulate

    t0 = time.perf_counter()
    row = {"key": run_key(cfg), **_values_row(values or {})}
    result = summary = None
    try:
        skip, tip0 = start_skip_reason(cfg)
        if skip is not None:
            row.update(status="ok", outcome="skipped", error=None, error_type=None, traceback=None,
                       outcome_reason=skip)
            if tip0 is not None:
                row.update(start_tip_x_m=float(tip0[0]), start_tip_y_m=float(tip0[1]))
            row["run_wall_s"] = time.perf_counter() - t0
            row["host"] = socket.gethostname()
            return row, None, None
        result, summary = simulate(cfg)
        outcome = outcome_of(summary)
        row.update(status="ok", outcome=outcome, error=summary.get("error") or None, error_type=None,
                   traceback=None)
        tip = result.log["r_t"][0] if len(result.log["t"]) else [math.nan] * 3
        flange = result.log["r"][0] if len(result.log["t"]) else [math.nan] * 3
        row.update(start_tip_x_m=float(tip[0]), start_tip_y_m=float(tip[1]),
                   start_flange_x_m=float(flange[0]), start_flange_y_m=float(flange[1]))
        row.update(_flatten({k: v for k, v in summary.items() if k not in ("paper", "error")}))
    except InfeasibleError as exc:  # the pre-flight refused it: counted and listed apart, with its reason
        row.update(status="ok", outcome="infeasible", error=str(exc), error_type="InfeasibleError", traceback=None,
                   outcome_reason=str(exc))
        outcome = "infeasible"
    except Exception as exc:  # noqa: BLE001 - a sweep records every failure and goes on
        row.update(status="failed", outcome="failed", error=f"{type(exc).__name__}: {exc}",
                   error_type=type(exc).__name__, traceback="".join(traceback.format_exc(limit=8)))
        outcome = "failed"
    row["run_wall_s"] = time.perf_counter() - t0
    row["host"] = socket.gethostname()
    keep = keep_log == "all" or (keep_log == "failed" and outcome != "tracked")
    return row, (result if keep else None), (summary if keep else None)


def run_one(cfg: dict) -> dict:
    """One run of a validated config -> one flat row; never raises.

    A pure function of its config (apart from the timing and host columns of
    :data:`VOLATILE_COLUMNS`): it builds and simulates with
    :func:`rfc.experiments.simulate` and flattens the summary (nested keys joined with
    dots, lists as JSON text). Columns: ``key``, ``status`` (ok | failed), ``outcome``
    (:func:`outcome_of`, or "failed"), ``error``, ``error_type``, ``traceback``, the
    start positions of tip and flange on the motion plane, the summary's numbers,
    ``run_wall_s`` and ``host``. Any exception is recorded in the row, not raised.
    """
    return _execute(cfg)[0]


def _task(task: dict) -> dict:
    """What a worker runs: one :class:`Run` as plain data -> row (+ result if kept)."""
    row, result, summary = _execute(task["config"], task["values"], task["keep_log"])
    row["index"] = task["index"]
    return {"row": row, "result": result, "summary": summary}


# ---------------------------------------------------------------------------- the table
def _parts_dir(out: Path) -> Path:
    return Path(out) / "parts"


def _part_files(out: Path) -> list[Path]:
    return sorted(_parts_dir(out).glob("part-*.parquet"))


def _arrow_table(rows: list[dict]):
    import pyarrow as pa

    cols: dict[str, list] = {}
    for r in rows:
        for k in r:
            cols.setdefault(k, [])
    for k in cols:
        cols[k] = [r.get(k) for r in rows]
    arrays = {}
    for k, vals in cols.items():
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
            if all(isinstance(v, int) for v in present) and len(present) == len(vals):
                arrays[k] = pa.array(vals, pa.int64())
            else:
                arrays[k] = pa.array([math.nan if v is None else float(v) for v in vals], pa.float64())
        elif present and all(isinstance(v, bool) for v in present):
            arrays[k] = pa.array(vals, pa.bool_())
        else:
            arrays[k] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    return pa.table(arrays)


def _write_part(out: Path, number: int, rows: list[dict]) -> Path:
    import pyarrow.parquet as pq

    parts = _parts_dir(out)
    parts.mkdir(parents=True, exist_ok=True)
    target = parts / f"part-{number:06d}.parquet"
    tmp = parts / f".{target.name}.tmp-{os.getpid()}"
    pq.write_table(_arrow_table(rows), tmp)
    os.replace(tmp, target)
    return target


def read_table(out: str | Path, plan_only: bool = True):
    """Every finished row of the sweep in ``out`` as a pandas DataFrame (one row per key).

    Reads each part and concatenates them (parts may differ in columns, e.g. a part of
    only failed runs has no summary columns). With ``plan_only`` the rows are limited to
    the keys of ``out/plan.json`` and sorted by plan index.
    """
    import pandas as pd

    out = Path(out)
    frames = [pd.read_parquet(p) for p in _part_files(out)]
    frames = [f for f in frames if len(f)]
    if not frames:
        return pd.DataFrame({"key": pd.Series(dtype=str), "status": pd.Series(dtype=str)})
    columns = list(dict.fromkeys(c for f in frames for c in f.columns))
    # a column that is empty in one part (e.g. entered_view_s when no run of it entered
    # the view) takes its type from the parts where it has values
    frames = [f.dropna(axis=1, how="all") for f in frames]
    df = pd.concat(frames, ignore_index=True, sort=False).reindex(columns=columns)
    df = df.drop_duplicates("key", keep="first")
    if plan_only and (out / "plan.json").is_file():
        keys = [r["key"] for r in json.loads((out / "plan.json").read_text())["runs"]]
        order = {k: i for i, k in enumerate(keys)}
        df = df[df["key"].isin(order)].copy()
        df["_order"] = df["key"].map(order)
        df = df.sort_values("_order").drop(columns="_order")
    return df.reset_index(drop=True)


def _finished_keys(out: Path) -> dict[str, str]:
    import pyarrow.parquet as pq

    done: dict[str, str] = {}
    for p in _part_files(out):
        t = pq.read_table(p, columns=["key", "status"]).to_pydict()
        for k, s in zip(t["key"], t["status"]):
            done.setdefault(k, s)
    return done


def status(out: str | Path) -> dict:
    """How many runs of the sweep in ``out`` are done, ok, failed and left."""
    out = Path(out)
    if not (out / "plan.json").is_file():
        raise RfcError(f"'{out}' is not a sweep folder (no plan.json); start one with rfc sweep SWEEP.toml --out {out}")
    keys = [r["key"] for r in json.loads((out / "plan.json").read_text())["runs"]]
    finished = _finished_keys(out)
    done = [finished[k] for k in keys if k in finished]
    return {"total": len(keys), "done": len(done), "ok": done.count("ok"), "failed": done.count("failed"),
            "left": len(keys) - len(done), "parts": len(_part_files(out)), "skipped_draws": _skipped_draws(out, keys)}


def _skipped_draws(out: Path, keys: list[str]) -> int:
    """How many of the plan's runs are done with the outcome ``skipped`` (start_skip_reason)."""
    import pyarrow.parquet as pq

    wanted, n = set(keys), set()
    for p in _part_files(out):
        t = pq.read_table(p, columns=["key", "outcome"]).to_pydict()
        n.update(k for k, o in zip(t["key"], t["outcome"]) if o == "skipped" and k in wanted)
    return len(n)


# ---------------------------------------------------------------------------- executors
def _crash_row(run: Run, reason: str) -> dict:
    return {"row": {"key": run.key, "index": run.index, **_values_row(run.values), "status": "failed",
                    "outcome": "failed", "error": reason, "error_type": "WorkerDied", "traceback": None},
            "result": None, "summary": None}


def _as_task(run: Run, keep_logs: str) -> dict:
    return {"index": run.index, "key": run.key, "values": run.values, "config": run.config, "keep_log": keep_logs}


def _local_pool(runs: list[Run], processes: int, keep_logs: str, fn: Callable) -> Iterator[tuple[Run, dict]]:
    """Runs on a ProcessPoolExecutor; a run whose worker process dies is retried once alone
    in a one-process pool, then recorded as failed with the reason.

    The processes are forked from a fork server that has imported rfc once (never from
    this process, which may have threads), so a new pool starts at once.
    """
    ctx = _mp_context()
    todo = deque(runs)
    suspects: deque[tuple[Run, str]] = deque()
    pool = _pool(processes, ctx)
    inflight: dict[cf.Future, Run] = {}
    try:
        while todo or inflight or suspects:
            broken = False
            while todo and len(inflight) < processes:  # few in flight: few suspects if one dies
                try:
                    f = pool.submit(fn, _as_task(todo[0], keep_logs))
                except cf.process.BrokenProcessPool:
                    broken = True
                    break
                inflight[f] = todo.popleft()
            if inflight and not broken:
                finished, _ = cf.wait(list(inflight), return_when=cf.FIRST_COMPLETED)
                for f in finished:
                    exc = f.exception()
                    if isinstance(exc, cf.process.BrokenProcessPool):
                        broken = True
                        continue  # handled below with the others in flight
                    run = inflight.pop(f)
                    if exc is None:
                        yield run, f.result()
                    else:  # the task itself could not run (e.g. it did not pickle)
                        yield run, _crash_row(run, f"{type(exc).__name__}: {exc}")
            if broken:  # a process died: which run killed it is unknown, so each in flight is a suspect
                for f, run in list(inflight.items()):
                    if f.done() and f.exception() is None:
                        yield run, f.result()
                    else:
                        suspects.append((run, "BrokenProcessPool: a process of the pool died while it ran"))
                inflight.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = _pool(processes, ctx)
            if suspects:  # one at a time, alone, while the main pool goes on with the rest
                run, first = suspects.popleft()
                yield run, _retry_alone(run, first, keep_logs, fn, ctx)
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - the pid was reused by another user's process
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:  # no /proc (not Linux) or gone meanwhile
        return True


def _watch_parent(pid: int, every_s: float = 0.5) -> None:
    """Pool initializer: end this worker once the sweep's process ``pid`` is gone.

    The workers are children of the fork server, not of the sweep, so nothing else stops
    them when the sweep is killed: without this they went on with the run in hand, a
    minute of both cores each, after a ``kill`` of the sweep.
    """
    import threading

    def watch():
        while True:
            time.sleep(every_s)
            if not _alive(pid):
                os._exit(70)

    threading.Thread(target=watch, name="rfc-watch-parent", daemon=True).start()


def _pool(processes: int, ctx) -> cf.ProcessPoolExecutor:
    return cf.ProcessPoolExecutor(max_workers=processes, mp_context=ctx, initializer=_watch_parent,
                                  initargs=(os.getpid(),))


_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")  # as Dask's nanny sets them


def _mp_context():
    try:
        ctx = multiprocessing.get_context("forkserver")
    except ValueError:  # pragma: no cover - no fork server on this platform
        return multiprocessing.get_context("spawn")
    from multiprocessing import forkserver

    ctx.set_forkserver_preload(["rfc.sweep", "rfc.experiments", "rfc.setup", "rfc.simulation", "rfc.results"])
    saved = {k: os.environ.get(k) for k in _ONE_THREAD}
    try:  # one process per run: no BLAS/OpenMP threads fighting over the cores
        for k in _ONE_THREAD:
            os.environ.setdefault(k, "1")
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return ctx


def _retry_alone(run: Run, first: str, keep_logs: str, fn: Callable, ctx) -> dict:
    with _pool(1, ctx) as solo:
        f = solo.submit(fn, _as_task(run, keep_logs))
        try:
            return f.result()
        except cf.process.BrokenProcessPool as exc:
            return _crash_row(run, "the worker process died while running it, twice (first: " + first
                              + f"; then alone: {type(exc).__name__})")
        except Exception as exc:  # noqa: BLE001
            return _crash_row(run, f"{type(exc).__name__}: {exc}")


def _dask(runs: list[Run], client, keep_logs: str, fn: Callable) -> Iterator[tuple[Run, dict]]:
    """Runs on a Dask cluster: one task per run (key ``rfc-run-<key>``, ``retries=1``); a run
    whose worker dies is rescheduled by the scheduler (``allowed-failures`` times: 1 on the
    LocalCluster that --workers starts), then recorded as failed with the reason."""
    from distributed import as_completed

    futures = {}
    for run in runs:
        f = client.submit(fn, _as_task(run, keep_logs), key=f"rfc-run-{run.key}", pure=False, retries=1)
        futures[f] = run
    try:
        for f in as_completed(list(futures)):
            run = futures.pop(f)
            if f.status == "finished":
                yield run, f.result()
            else:
                exc = f.exception()
                yield run, _crash_row(run, f"{type(exc).__name__}: {exc}")
            f.release()
    finally:
        for f in futures:
            f.cancel()


# ---------------------------------------------------------------------------- the sweep
def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


class _Lock:
    """An exclusive lock on ``DIR/.lock`` (released when the process ends, however it ends)."""

    def __init__(self, out: Path):
        self.path = out / ".lock"

    def __enter__(self):
        import fcntl

        self.fh = open(self.path, "w")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise RfcError(f"another rfc sweep is writing to '{self.path.parent}'; wait for it or choose "
                           "another --out") from None
        return self

    def __exit__(self, *exc):
        self.fh.close()
        return False


def _prepare(spec: SweepSpec, out: Path, runs: list[Run]) -> None:
    from .results import config_text

    out.mkdir(parents=True, exist_ok=True)
    old = out / "sweep.toml"
    if not old.is_file() and any(p.name != ".lock" for p in out.iterdir()):
        raise RfcError(f"'{out}' exists and is not a sweep folder (no sweep.toml); choose another --out")
    if old.is_file() and old.read_text() != spec.text:
        raise RfcError(f"'{out}' holds another sweep (its sweep.toml differs from this one); rerun with the "
                       "same sweep file to resume it, or choose another --out")
    if not old.is_file():
        _write_text(old, spec.text)
    _write_text(out / "base.toml", config_text(spec.base))
    meta = {"name": spec.name, "sweep_file": str(spec.path) if spec.path else None, "rfc_version": __version__,
            "swept": spec.swept, "success": list(spec.success),
            "runs": [{"index": r.index, "key": r.key, "values": r.values} for r in runs]}
    _write_text(out / "plan.json", json.dumps(meta, indent=1, default=str) + "\n")


def _keep(out: Path, row: dict, payload: dict, run: Run) -> None:
    from .results import RunFolder, config_text, write_run

    target = out / "logs" / run.key
    with RunFolder(target, overwrite=True) as tmp:
        if payload.get("result") is not None:
            write_run(tmp, payload["result"], payload["summary"])
        else:
            (tmp / "config.toml").write_text(config_text(run.config))
            (tmp / "error.txt").write_text((row.get("error") or "") + "\n\n" + (row.get("traceback") or ""))


def run_sweep(spec: SweepSpec | str | Path, out: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, processes: int | None = None, keep_logs: str = "failed",
              limit: int | None = None, progress: bool = True, batch_size: int = 16,
              flush_seconds: float = 10.0, figures: bool = True, fn: Callable = _task,
              connect_timeout: float = 30.0) -> dict:
    """Run the runs of a sweep that are not finished in ``out`` yet; returns counts.

    Engine: ``scheduler`` (``tcp://HOST:PORT``) a running Dask cluster; else ``workers``
    a Dask ``LocalCluster`` of that many processes; else a local process pool of
    ``processes`` (default: every core). Finished rows are written as a new part every
    ``batch_size`` rows or ``flush_seconds``, and at the end or on an interruption.
    ``keep_logs``: failed (every run not tracked) | all | none write full run folders to
    ``out/logs/<key>/``. ``limit`` stops after that many runs (the rest stay left).
    ``fn`` is the task function (tests swap it; it must be importable by the workers).
    ``connect_timeout``: seconds to wait for the ``scheduler`` to answer.
    """
    if keep_logs not in KEEP_LOGS:
        raise ConfigError("--keep-logs", keep_logs, "one of " + ", ".join(KEEP_LOGS))
    for name, n in (("--workers", workers), ("--jobs", processes)):
        if n is not None and (not isinstance(n, int) or n < 1):
            raise ConfigError(name, n, "an integer >= 1")
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    out = Path(out)
    runs = plan(spec)
    out.mkdir(parents=True, exist_ok=True)
    with _Lock(out):
        _prepare(spec, out, runs)
        finished = _finished_keys(out)
        todo = [r for r in runs if r.key not in finished]
        skipped = len(runs) - len(todo)
        if limit is not None:
            todo = todo[:max(0, int(limit))]
        counts = {"total": len(runs), "skipped": skipped, "computed": 0, "ok": 0, "failed": 0}
        next_part = max((int(p.stem.split("-")[1]) for p in _part_files(out)), default=-1) + 1
        buffer: list[dict] = []
        last_flush = time.monotonic()

        def flush():
            nonlocal next_part, last_flush
            if buffer:
                _write_part(out, next_part, buffer)
                next_part += 1
                buffer.clear()
            last_flush = time.monotonic()

        bar = results = None
        cluster = client = None
        try:
            if todo:
                from tqdm import tqdm

                bar = tqdm(total=len(todo), desc=f"sweep {spec.name}", unit="run", file=sys.stderr,
                           disable=not progress, dynamic_ncols=True, smoothing=0.1)
                if scheduler or workers:
                    client, cluster = _dask_client(scheduler, workers, connect_timeout)
                    results = _dask(todo, client, keep_logs, fn)
                else:
                    results = _local_pool(todo, processes or os.cpu_count() or 1, keep_logs, fn)
                for run, payload in results:
                    row = payload["row"]
                    row.setdefault("index", run.index)
                    if payload.get("result") is not None or (row["status"] == "failed" and keep_logs != "none"):
                        _keep(out, row, payload, run)
                    buffer.append(row)
                    counts["computed"] += 1
                    counts["ok" if row["status"] == "ok" else "failed"] += 1
                    bar.update(1)
                    bar.set_postfix(ok=counts["ok"], failed=counts["failed"], refresh=False)
                    if len(buffer) >= batch_size or time.monotonic() - last_flush >= flush_seconds:
                        flush()
        finally:
            flush()  # what finished is kept, also on an interruption
            if results is not None:
                results.close()
            if bar is not None:
                bar.close()
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        st = status(out)
        counts.update(done=st["done"], left=st["left"], done_ok=st["ok"], done_failed=st["failed"])
        table = read_table(out)
        if len(table):
            import pyarrow as pa
            import pyarrow.parquet as pq

            tmp = out / f".table.parquet.tmp-{os.getpid()}"
            pq.write_table(pa.Table.from_pandas(table, preserve_index=False), tmp)
            os.replace(tmp, out / "table.parquet")
            if figures:
                from .sweep_plots import save_figures

                save_figures(table, spec, out / "figures")
        counts["outcomes"] = {o: int(n) for o, n in table["outcome"].value_counts().items()} if len(table) else {}
    return counts


# Dask's periodic work that a batch of CPU-bound runs does not need, for the LocalCluster
# rfc starts: on 2 cores it took 7 % of a core in the driver (scheduler, nannies, client)
# and 6 % of each worker's run time beside the run itself; with these, 2 % and 0.5 %
# (docs/sweeps.md, "Dask's own CPU"). A killed worker's run is retried once.
LOCAL_CLUSTER_CONFIG = {
    "distributed.scheduler.allowed-failures": 1,
    "distributed.worker.profile.enabled": False,  # the statistical profiler samples each task every 10 ms
    "distributed.admin.tick.interval": "500ms",  # event-loop health check (default 20 ms), in every process
    "distributed.admin.system-monitor.interval": "5s",  # psutil readings for the dashboard (default 500 ms)
    "distributed.worker.memory.monitor-interval": "1s",  # the nannies' memory check (default 100 ms)
}


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded processes for a sweep, with
    :data:`LOCAL_CLUSTER_CONFIG` (the workers take it when they start) and a dashboard on a
    free port."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                            dashboard_address=":0")  # no fixed port: another cluster may hold 8787


def _dask_client(scheduler: str | None, workers: int | None, connect_timeout: float = 30.0):
    from distributed import Client

    if scheduler:
        try:
            return Client(scheduler, timeout=f"{connect_timeout}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise RfcError(f"cannot reach the Dask scheduler at {scheduler!r} ({type(exc).__name__}: {exc}); "
                           "start one with 'dask scheduler' or drop --scheduler") from None
    cluster = local_cluster(workers)
    return Client(cluster), cluster
