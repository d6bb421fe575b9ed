"""Named layouts of the compiled kernels' flat arrays, and their compile-time accessors.

The kernels keep flat float/int arrays at their boundary (that is what makes a step cheap);
each record is described once, as a :class:`Layout`: a table of rows
(name, size, logged, unit, meaning). The table generates the offsets, the packing, the
views of the Python objects and the log's descriptions; the kernels read fields by name
through accessors made here (``par(P, "k_p")``, ``seg(S, I, "theta_d")``), numba
overloads with ``inline="always", prefer_literal=True`` that turn the literal name into
the constant offset at compile time: no offset is looked up at run time, and a name
that is not in the table is a typing error naming the table and the name.

Two kinds of record:

* **fixed** (every size an int): the offsets are constants.
  :func:`fixed_accessors` gives ``get(a, name)`` (the scalar a[o]), ``put(a, name, value)``
  and ``view(a, name)`` (a[o:o + size]; a row of size ``None`` is the tail a[o:]).
* **sized** (sizes depend on the problem: n, nd, nk, ...): the offsets live in an int
  vector ``I`` (entry ``base + i`` is row i's offset, ``base + len`` the end, the rows are
  contiguous), written once by :meth:`Layout.place`. :func:`slot_accessor` gives
  ``seg(a, I, name)`` = a[I[base + i]:I[base + i + 1]].

Keep a table in the kernels' own file: numba's cache keys on the source file of the
kernel it compiled, so a changed table must change that file (docs/quirks.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import types
from numba.core.errors import TypingError
from numba.extending import overload


class Field(NamedTuple):
    """One row of a record: ``size`` an int, an expression of the dimensions (e.g. ``"6*n"``) or
    None (the tail of a fixed record); ``logged`` whether the log keeps it (and as which name:
    True for the row's own name, a string for another)."""

    name: str
    size: object
    logged: object
    unit: str
    meaning: str


class Layout:
    """One record: a table of :class:`Field` rows laid out contiguously in this order."""

    def __init__(self, name: str, rows, start: int = 0):
        self.name = name
        self.rows = tuple(Field(*r) for r in rows)
        self.start = int(start)
        self.names = tuple(r.name for r in self.rows)
        if len(set(self.names)) != len(self.names):
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise ValueError(f"layout {name}: duplicate field names {dup}")
        self.index = {r.name: i for i, r in enumerate(self.rows)}
        self.fixed = all(isinstance(r.size, int) or r.size is None for r in self.rows)
        if self.fixed:
            o = self.start
            self.offset, self.sizes = {}, {}
            for r in self.rows:
                self.offset[r.name] = o
                self.sizes[r.name] = r.size
                if r.size is not None:
                    o += r.size
            self.end = o  # one past the last fixed-size field (where a tail starts)

    def __len__(self) -> int:
        return len(self.rows)

    def __contains__(self, name) -> bool:
        return name in self.index

    def row(self, name: str) -> Field:
        try:
            return self.rows[self.index[name]]
        except KeyError:
            raise KeyError(f"layout {self.name} has no field {name!r}; it has {', '.join(self.names)}") from None

    def size_of(self, name: str, dims: dict | None = None) -> int:
        """The size of field ``name`` for the dimensions ``dims`` (n, nd, ...)."""
        s = self.row(name).size
        if isinstance(s, int):
            return s
        if s is None:
            raise ValueError(f"layout {self.name}: {name} is the record's tail (its size is the rest)")
        return int(eval(s, {"max": max, "min": min}, dict(dims or {})))  # noqa: S307 - the tables' own strings

    def slots(self, dims: dict | None = None, start: int | None = None) -> dict[str, tuple[int, int]]:
        """name -> (offset, size), contiguous from ``start`` (default the layout's own)."""
        o = self.start if start is None else int(start)
        out = {}
        for r in self.rows:
            m = self.size_of(r.name, dims)
            out[r.name] = (o, m)
            o += m
        return out

    def total(self, dims: dict | None = None) -> int:
        return sum(self.size_of(r.name, dims) for r in self.rows)

    def place(self, I: np.ndarray, base: int, dims: dict | None = None, start: int = 0) -> dict:
        """Write the offsets of the rows (from ``start``) into I[base:base + len + 1] (the last
        entry is the end) for :func:`slot_accessor`; returns :meth:`slots`."""
        sl = self.slots(dims, start)
        for i, r in enumerate(self.rows):
            I[base + i] = sl[r.name][0]
        last = sl[self.rows[-1].name]
        I[base + len(self.rows)] = last[0] + last[1]
        return sl

    def pack(self, arr: np.ndarray, values: dict, dims: dict | None = None, start: int | None = None) -> None:
        """Write ``values`` (name -> number or array, flattened row-major) into ``arr`` at the fields' places."""
        sl = self.slots(dims, start) if not self.fixed or start is not None else None
        for name, v in values.items():
            if sl is None:
                o, m = self.offset[self.row(name).name], self.sizes[name]
            else:
                o, m = sl[name]
            v = np.ascontiguousarray(v, dtype=arr.dtype).reshape(-1)
            if m is None:
                m = v.size
            if v.size != m:
                raise ValueError(f"layout {self.name}: field {name} has {m} entries, got {v.size}")
            arr[o:o + m] = v

    def unpack(self, arr: np.ndarray, dims: dict | None = None, start: int | None = None) -> dict:
        """name -> a view of ``arr`` (the inverse of :meth:`pack`)."""
        if self.fixed and start is None:
            return {r.name: (arr[self.offset[r.name]:] if r.size is None else
                             arr[self.offset[r.name]:self.offset[r.name] + r.size]) for r in self.rows}
        return {k: arr[o:o + m] for k, (o, m) in self.slots(dims, start).items()}

    def describe(self) -> str:
        """The table as markdown (docs)."""
        lines = [f"| {self.name} field | size | logged | unit | meaning |", "|---|---|---|---|---|"]
        for r in self.rows:
            lines.append(f"| `{r.name}` | {r.size if r.size is not None else 'rest'} | "
                         f"{'yes' if r.logged else ''} | {r.unit} | {r.meaning} |")
        return "\n".join(lines)


def _name(layout: Layout, name, what: str) -> str:
    if not isinstance(name, types.StringLiteral):
        raise TypingError(f"{what}: the field of layout {layout.name} must be a literal string, got {name}")
    v = name.literal_value
    if v not in layout.index:
        raise TypingError(f"{what}: layout {layout.name} has no field {v!r}; it has {', '.join(layout.names)}")
    return v


def fixed_accessors(layout: Layout, prefix: str):
    """``(get, put, view)`` for a fixed layout: get(a, name) -> a[o]; put(a, name, value): a[o] = value;
    view(a, name) -> a[o:o + size] (a[o:] for the tail). Usable from Python and, with a literal name,
    from numba kernels, where the offset is a compile-time constant."""
    off, sizes = layout.offset, layout.sizes

    def get(a, name):
        return a[off[layout.row(name).name]]

    def put(a, name, value):
        a[off[layout.row(name).name]] = value

    def view(a, name):
        o, m = off[layout.row(name).name], sizes[name]
        return a[o:] if m is None else a[o:o + m]

    get.__name__, put.__name__, view.__name__ = f"{prefix}get", f"{prefix}put", f"{prefix}view"
    for f, what in ((get, "the scalar"), (put, "writes the scalar"), (view, "the view")):
        f.__doc__ = f"{what} of a field of layout {layout.name} (compile-time offset in a kernel)"

    @overload(get, inline="always", prefer_literal=True)
    def _get(a, name):
        o = off[_name(layout, name, get.__name__)]

        def impl(a, name):
            return a[o]

        return impl

    @overload(put, inline="always", prefer_literal=True)
    def _put(a, name, value):
        o = off[_name(layout, name, put.__name__)]

        def impl(a, name, value):
            a[o] = value

        return impl

    @overload(view, inline="always", prefer_literal=True)
    def _view(a, name):
        key = _name(layout, name, view.__name__)
        o, m = off[key], sizes[key]
        if m is None:
            def impl(a, name):
                return a[o:]
        else:
            e = o + m

            def impl(a, name):
                return a[o:e]

        return impl

    return get, put, view


def slot_accessor(layout: Layout, base: int, prefix: str):
    """``seg(a, I, name)`` = a[I[base + i]:I[base + i + 1]] for row i of a sized layout whose
    offsets :meth:`Layout.place` wrote into I at ``base`` (a compile-time index into I)."""

    def seg(a, I, name):  # noqa: E741
        i = base + layout.index[layout.row(name).name]
        return a[I[i]:I[i + 1]]

    seg.__name__ = prefix
    seg.__doc__ = f"the segment of a field of layout {layout.name} (offsets in I[{base}:])"

    @overload(seg, inline="always", prefer_literal=True)
    def _seg(a, I, name):  # noqa: E741
        i = base + layout.index[_name(layout, name, prefix)]
        j = i + 1

        def impl(a, I, name):  # noqa: E741
            return a[I[i]:I[j]]

        return impl

    return seg


def slot_offset_accessor(layout: Layout, base: int, prefix: str):
    """``off(I, name)`` = I[base + i], the offset of row i (to index a field's first entry)."""

    def off(I, name):  # noqa: E741
        return I[base + layout.index[layout.row(name).name]]

    off.__name__ = prefix

    @overload(off, inline="always", prefer_literal=True)
    def _off(I, name):  # noqa: E741
        i = base + layout.index[_name(layout, name, prefix)]

        def impl(I, name):  # noqa: E741
            return I[i]

        return impl

    return off


def index_accessor(layout: Layout, base: int, prefix: str):
    """``ivec(I, name)`` = I[I[base + i]:I[base + i + 1]]: a sized field of the int vector I itself
    (the index vectors at its tail)."""

    def ivec(I, name):  # noqa: E741
        i = base + layout.index[layout.row(name).name]
        return I[I[i]:I[i + 1]]

    ivec.__name__ = prefix

    @overload(ivec, inline="always", prefer_literal=True)
    def _ivec(I, name):  # noqa: E741
        i = base + layout.index[_name(layout, name, prefix)]
        j = i + 1

        def impl(I, name):  # noqa: E741
            return I[I[i]:I[j]]

        return impl

    return ivec


def follow_sources(kernels, *modules) -> list[str]:
    """Make numba's on-disk cache of ``kernels`` follow the source files of ``modules`` too.

    numba keys a cached kernel on its own file only: a kernel that calls (and so inlines) the kernels
    or layout tables of another file keeps their old code, silently, after that file changed
    (docs/quirks.md). This hashes the modules' files and, when the hash differs from the one stored
    beside the kernel's cache, flushes that kernel's cache index, so that it compiles afresh. Call it
    at import, after the kernels are defined. Returns the names of the kernels it flushed."""
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    for m in modules:
        h.update(Path(m.__file__).read_bytes())
    digest = h.hexdigest()
    flushed = []
    for k in kernels:
        cache = getattr(k, "_cache", None)
        path = getattr(cache, "cache_path", None)
        if not path:
            continue
        stamp = Path(path) / f"{k.py_func.__module__}.{k.py_func.__qualname__}.deps"
        try:
            old = stamp.read_text()
        except OSError:
            old = None
        if old != digest:
            cache.flush()
            flushed.append(k.py_func.__qualname__)
            try:
                stamp.write_text(digest)
            except OSError:
                pass
    return flushed
