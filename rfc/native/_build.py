"""Build rfc_native.cpp against the `pin` wheel's Pinocchio (headers and libpinocchio_default).

    python -m rfc.native.build [--compiler g++] [--force]   # rfc/native/build.py: this module's main()

One g++ command (no cmake): C++17, -O3 -DNDEBUG, Pinocchio's compile definitions (those of
its cmake config, cmeel.prefix/lib/cmake/pinocchio/pinocchioTargets.cmake:
``BOOST_MPL_LIMIT_LIST_SIZE=30`` ... and ``PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION``, so the
algorithms link to the wheel's own instantiations), Eigen's headers from ``cmeel-eigen``, an
rpath to the wheel's lib folder. No ``-march=native``: the wheel was built for generic
x86-64, and AVX could change Eigen's alignment (EIGEN_MAX_STATIC_ALIGN_BYTES) on one side of
the ABI only (a precaution).

The library goes into a per-venv cache folder, ``<sys.prefix>/share/rfc-native/<key>/``
(or ``~/.cache/rfc-native`` when the venv is read-only), never the git tree; ``<key>`` hashes
the source, the flags, the compiler's version and the ``pin`` version, so a new wheel or a
changed source builds again and an unchanged one is reused. Beside it, ``source-key`` records the
source, the pin version and the wheel's folder without the compiler: a process with no compiler
(``CXX`` unset and no ``g++`` on PATH, or a worker image without one) uses a library built
before for the same source and wheel (:func:`prebuilt`). A missing compiler with no such library, missing
headers or a failed compile give ONE :class:`NativeUnavailable` warning and ``None``: rfc
then keeps its Python path. The build always exits 0.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

SOURCE = Path(__file__).with_name("rfc_native.cpp")
LIB_NAME = "librfc_native.so"
DEFINES = (  # pinocchioTargets.cmake: pinocchio_headers and pinocchio_default's INTERFACE_COMPILE_DEFINITIONS
    "BOOST_MPL_LIMIT_LIST_SIZE=30",
    "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "BOOST_FUSION_INVOKE_MAX_ARITY=12",
    "PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
    "NDEBUG",
)
OPT = ("-std=c++17", "-O3", "-fPIC", "-shared", "-w")


class NativeUnavailable(RuntimeWarning):
    """The C++ path cannot be built or loaded: rfc keeps its Python path."""


_warned = False


def unavailable_text(reason: str) -> str:
    """The text of the :class:`NativeUnavailable` warning for ``reason`` (``rfc check`` prints the same line)."""
    return (f"rfc.native: the C++ path over Pinocchio is unavailable ({reason}); "
            "rfc uses its Python path (the same results, slower)")


def warn_once(reason: str) -> None:
    """The one warning a process gets when the native path is unavailable (and why)."""
    global _warned
    if not _warned:
        _warned = True
        # warn_explicit at "rfc.native": a file name with no source, so Python prints the message alone, not a
        # line of rfc's own code (what warn's stacklevel would point at from inside the package)
        warnings.warn_explicit(unavailable_text(reason), NativeUnavailable,
                               filename="rfc.native", lineno=0, module="rfc.native")


def pin_prefix() -> Path | None:
    """The wheel's cmeel.prefix (include/, lib/), found from the installed pinocchio module."""
    try:
        import pinocchio
    except ImportError:
        return None
    p = Path(pinocchio.__file__).resolve()
    for parent in p.parents:
        if parent.name == "cmeel.prefix":
            return parent
    return None


def pin_version() -> str:
    import pinocchio

    return str(pinocchio.__version__)


def compiler_flags(prefix: Path) -> list[str]:
    """The compile and link flags (after the compiler, before the source)."""
    inc, lib = prefix / "include", (prefix / "lib").resolve()
    return [*OPT, *(f"-D{d}" for d in DEFINES), f"-I{inc}", f"-I{inc / 'eigen3'}",
            f"-L{lib}", f"-Wl,-rpath,{lib}"]


def _libs() -> list[str]:
    return ["-lpinocchio_default", "-lboost_serialization"]


def cache_root() -> Path:
    """``$RFC_NATIVE_CACHE`` when set, else ``<sys.prefix>/share/rfc-native`` when writable, else
    ``~/.cache/rfc-native``."""
    own = os.environ.get("RFC_NATIVE_CACHE")
    if own:
        Path(own).mkdir(parents=True, exist_ok=True)
        return Path(own)
    venv = Path(sys.prefix) / "share" / "rfc-native"
    try:
        venv.mkdir(parents=True, exist_ok=True)
        if os.access(venv, os.W_OK):
            return venv
    except OSError:
        pass
    home = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "rfc-native"
    home.mkdir(parents=True, exist_ok=True)
    return home


@functools.lru_cache(maxsize=8)
def _compiler_version(cxx: str) -> str | None:
    """The first line of ``cxx --version`` (None if it does not run), asked once per compiler path a process: each
    run's ``cold_kernels`` and the loop's ``available`` ask it (4-7 ms a run of a sweep, sweep19d)."""
    try:
        r = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.splitlines()[0] if r.returncode == 0 and r.stdout else None


def cache_key(cxx_version: str, flags: list[str]) -> str:
    h = hashlib.sha256()
    for part in (SOURCE.read_bytes(), pin_version().encode(), cxx_version.encode(), " ".join(flags).encode()):
        h.update(part)
        h.update(b"\0")
    return h.hexdigest()[:16]


#: beside each built library: the key of what it was built from without the compiler (:func:`source_key`)
SOURCE_KEY_FILE = "source-key"


def source_key(prefix: Path) -> str:
    """The source, the ``pin`` version and the wheel's folder a library was built for, without the compiler: what a
    machine with no compiler matches to use a library built before (:func:`prebuilt`)."""
    h = hashlib.sha256()
    for part in (SOURCE.read_bytes(), pin_version().encode(), str(prefix.resolve()).encode()):
        h.update(part)
        h.update(b"\0")
    return h.hexdigest()[:16]


def prebuilt(prefix: Path) -> Path | None:
    """A library of the cache built for this source, pin version and wheel by any compiler (its
    :data:`SOURCE_KEY_FILE` says so), for a machine or a worker image without a compiler; the newest if several."""
    want, found = source_key(prefix), []
    for d in cache_root().iterdir():
        try:
            if (d / SOURCE_KEY_FILE).read_text().strip() == want and (d / LIB_NAME).is_file():
                found.append(d / LIB_NAME)
        except OSError:
            continue
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def default_compiler() -> str:
    return os.environ.get("CXX") or "g++"


def cached_library(compiler: str | None = None) -> Path | None:
    """The cached library for this source, compiler and pin version if it is built, else None
    (no build, no warning)."""
    prefix = pin_prefix()
    cxx = shutil.which(compiler or default_compiler())
    ver = _compiler_version(cxx) if cxx else None
    if prefix is None:
        return None
    if ver is None:  # no compiler here: a library built before for this source and wheel still serves
        return prebuilt(prefix)
    path = cache_root() / cache_key(ver, compiler_flags(prefix)) / LIB_NAME
    return path if path.is_file() else None


def unbuildable_reason(compiler: str | None = None) -> str | None:
    """Why :func:`build` would fail before it compiles anything (no pin prefix, missing headers, no working
    compiler and no library built before: the reason of its one warning), or None (a compile that fails can
    only be known by trying it). Builds nothing and warns nothing: what ``rfc check`` asks."""
    prefix = pin_prefix()
    if prefix is None:
        return "the pin wheel's cmeel.prefix was not found"
    missing = [str(p) for p in (prefix / "include" / "pinocchio" / "multibody.hpp",
                                prefix / "include" / "eigen3" / "Eigen" / "Core",
                                prefix / "lib" / "libpinocchio_default.so") if not p.exists()]
    if missing:
        return f"missing {', '.join(missing)}; Eigen's headers come from the cmeel-eigen package"
    cxx_name = compiler or default_compiler()
    cxx = shutil.which(cxx_name)
    if (_compiler_version(cxx) if cxx else None) is None and prebuilt(prefix) is None:
        return (f"no working C++ compiler {cxx_name!r} (set CXX to another) and no library built before for "
                "this source and pin version")
    return None


def build(compiler: str | None = None, force: bool = False, verbose: bool = False) -> Path | None:
    """The library's path, built if it is not in the cache (or ``force``); None with one
    :class:`NativeUnavailable` warning when the compiler, the headers or the compile fail
    (the first three: :func:`unbuildable_reason`)."""
    why = unbuildable_reason(compiler)
    if why is not None:
        warn_once(why)
        return None
    prefix = pin_prefix()
    cxx_name = compiler or default_compiler()
    cxx = shutil.which(cxx_name)
    ver = _compiler_version(cxx) if cxx else None
    if ver is None:
        return prebuilt(prefix)
    flags = compiler_flags(prefix)
    out_dir = cache_root() / cache_key(ver, flags)
    out = out_dir / LIB_NAME
    if out.is_file() and not force:
        if not (out_dir / SOURCE_KEY_FILE).is_file():  # built before the key was kept
            (out_dir / SOURCE_KEY_FILE).write_text(source_key(prefix) + "\n")
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)  # concurrent builds: each its own file, then an atomic rename
    os.close(fd)
    cmd = [cxx, *flags, str(SOURCE), "-o", tmp, *_libs()]
    if verbose:
        print("[rfc] " + " ".join(cmd), flush=True)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        warn_once(f"{cxx} failed to start: {e}")
        return None
    if r.returncode != 0:
        Path(tmp).unlink(missing_ok=True)
        tail = "\n".join((r.stderr or r.stdout).strip().splitlines()[-5:])
        warn_once(f"{cxx} exited with {r.returncode}: {tail}")
        return None
    os.replace(tmp, out)
    (out_dir / SOURCE_KEY_FILE).write_text(source_key(prefix) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compiler", default=None, help="the C++ compiler (default: $CXX or g++)")
    ap.add_argument("--force", action="store_true", help="build again even if the cache has it")
    args = ap.parse_args(argv)
    warnings.simplefilter("always", NativeUnavailable)
    cached = cached_library(args.compiler)
    if cached and not args.force:
        print(f"[rfc] native library up to date: {cached}")
        return 0
    print("[rfc] building the native library over Pinocchio's C++ (a few minutes, once per source and pin version)",
          flush=True)
    path = build(args.compiler, force=args.force, verbose=False)
    print(f"[rfc] native library: {path}" if path else "[rfc] native library not built: rfc uses its Python path")
    return 0
