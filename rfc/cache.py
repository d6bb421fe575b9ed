"""A per-process cache of what is the same for every run of a sweep (issue #19, item 3).

A sweep worker runs many draws of one base config; the draws change the truth (the true tool and
camera) and the start, not the known arm's URDF, the trajectory or the image regions. What is computed
from those alone is the same in every run, and :func:`memo` keeps it for the process:

* the known arm's Pinocchio model, parsed from its URDF (:func:`rfc.setup.known_arm`), with the
  arm's geometry the design derives from it (:func:`rfc.design.arm_geometry`);
* the compiled trajectory (:func:`rfc.trajectory.for_config`, every kind but a table read from a file);
* the pre-flight's and the summary's static region checks P0 and P1
  (:func:`rfc.monitor.static_region_preconditions`);
* the box's grid of configurations (:func:`rfc.design.box_configurations`) and the seek's tour
  (:func:`rfc.design.seek_positions`: the pre-flight's first-torque build and the run's
  build ask for it with the same resolved nominal view, once a draw), the nominal and hypothesis cameras
  (:func:`rfc.setup.make_camera` for ``camera.nominal`` tables: immutable, with their footprints), the
  scaled form's normalisations (:func:`rfc.setup._gain_scales_kept`: nominal knowledge and a seed only).

A value is found again only by a key that holds *every* input it is computed from, as numbers: the
inputs are encoded exactly (floats by their bits, arrays by dtype, shape and bytes, dicts by sorted
key; :func:`fingerprint`) and hashed. A changed input, however small, is a fresh key and a fresh
computation; nothing is ever looked up by a name alone. The truth is never part of what is cached
here (the plant with its true tool is built fresh for every run). Values are copied on the way out
(:func:`memo`'s ``copy``) so that a caller that changes what it got cannot change the next run's.

``RFC_CACHE=0`` in the environment turns the cache off (every call computes), which is how the
tests compare a cached run with an uncached one; :data:`DISABLED` turns off single names (what
``scripts/overhead.py --ab --before sweep19d`` times); :func:`stats` counts hits and misses per name.
"""

from __future__ import annotations

import copy as _copy
import hashlib
import os
import struct
from collections import OrderedDict
from pathlib import PurePath
from typing import Any, Callable

import numpy as np

#: entries kept per name (least recently used dropped first); a sweep has one base config
MAX_ENTRIES = 16

#: names :func:`memo` computes afresh every time (neither read nor stored), beside ``RFC_CACHE=0`` for all
DISABLED: set[str] = set()

_store: dict[str, OrderedDict] = {}
_stats: dict[str, dict[str, int]] = {}


def enabled() -> bool:
    """False when ``RFC_CACHE`` is ``0`` (or ``off``/``false``/``no``)."""
    return os.environ.get("RFC_CACHE", "1").strip().lower() not in ("0", "off", "false", "no")


def _encode(obj: Any, h) -> None:
    """Feed an exact, type-tagged encoding of ``obj`` into the hash ``h``."""
    if obj is None:
        h.update(b"N")
    elif isinstance(obj, bool):
        h.update(b"T" if obj else b"F")
    elif isinstance(obj, (int, np.integer)):
        h.update(b"i" + str(int(obj)).encode() + b";")
    elif isinstance(obj, (float, np.floating)):
        h.update(b"f" + struct.pack("<d", float(obj)))
    elif isinstance(obj, str):
        b = obj.encode()
        h.update(b"s" + str(len(b)).encode() + b":" + b)
    elif isinstance(obj, bytes):
        h.update(b"b" + str(len(obj)).encode() + b":" + obj)
    elif isinstance(obj, PurePath):
        _encode(str(obj), h)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(b"a" + a.dtype.str.encode() + str(a.shape).encode())
        if a.dtype == object:
            for x in a.ravel():
                _encode(x, h)
        else:
            h.update(a.tobytes())
    elif isinstance(obj, dict):
        h.update(b"d" + str(len(obj)).encode() + b"{")
        for k in sorted(obj, key=lambda k: (type(k).__name__, str(k))):
            _encode(k, h)
            _encode(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update((b"l" if isinstance(obj, list) else b"t") + str(len(obj)).encode() + b"[")
        for x in obj:
            _encode(x, h)
        h.update(b"]")
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("rfc"):
        h.update(b"o" + f"{type(obj).__module__}.{type(obj).__qualname__}".encode())
        _encode(vars(obj), h)
    else:
        raise TypeError(f"rfc.cache: cannot fingerprint a {type(obj).__qualname__}; give its inputs as numbers")


def fingerprint(*parts: Any) -> str:
    """SHA-256 (hex) of an exact encoding of ``parts`` (numbers, strings, arrays, lists, dicts and rfc
    objects by their attributes). Equal parts give equal fingerprints; any changed bit a different one."""
    h = hashlib.sha256()
    _encode(parts, h)
    return h.hexdigest()


def memo(name: str, key_parts: Any, compute: Callable[[], Any], copy: Callable[[Any], Any] | None = _copy.deepcopy):
    """``compute()``, or the value an earlier call with the same ``name`` and ``key_parts`` computed.

    ``key_parts`` must hold every input ``compute`` reads. ``copy`` is applied to what is returned
    (a deep copy by default; ``None`` for values nobody changes, such as a tuple of bools), both to a
    new value (so the stored one is never the caller's) and to a stored one."""
    st = _stats.setdefault(name, {"hits": 0, "misses": 0})
    if not enabled() or name in DISABLED:
        st["misses"] += 1
        return compute()
    key = fingerprint(key_parts)
    store = _store.setdefault(name, OrderedDict())
    if key in store:
        store.move_to_end(key)
        st["hits"] += 1
        value = store[key]
    else:
        st["misses"] += 1
        value = compute()
        store[key] = value
        while len(store) > MAX_ENTRIES:
            store.popitem(last=False)
    return copy(value) if copy is not None else value


def clear() -> None:
    """Forget every stored value and count."""
    _store.clear()
    _stats.clear()


def stats() -> dict[str, dict[str, int]]:
    """{name: {"hits": n, "misses": m}} since the process started (or :func:`clear`)."""
    return {k: dict(v) for k, v in _stats.items()}
