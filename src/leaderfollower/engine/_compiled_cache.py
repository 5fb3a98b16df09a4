"""Keep Numba's on-disk cache honest across modules.

Numba keys a cached compiled function on the file that defines it, so ``fleet_rhs`` in
closedloop.py would keep running an old ``control.error_rates`` after control.py was edited: a
researcher changing a control law would silently simulate the previous one. At import, this
compares a hash of the sources compiled code can come from (``COMPILED_LAYERS``, and any other
module that compiles a function) with the one the cache was built from, and drops the cached
machine code of the whole package when they differ, so it is recompiled from the current
sources. An edit elsewhere (a figure, the command line, a docstring of the views) keeps the cache.
``OPENBLAS_CORETYPE`` is hashed with them: it chooses the OpenBLAS kernels, whose summation order
the ensemble's lanes compile in as a constant (:mod:`leaderfollower.engine.lanes.openblas`), on
the same CPU (which Numba's cache keys on). With ``NUMBA_CACHE_DIR`` set, Numba writes its cache
in that folder (one subfolder per source folder), and that is where the check looks.
"""

from __future__ import annotations

import hashlib
import os
from itertools import chain
from pathlib import Path

STAMP = "compiled-from.sha256"
COMPILED_LAYERS = ("core", "signals", "engine")
"""The subpackages whose functions compiled code calls (the rest compiles nothing of its own)."""


def compiled_sources(package: Path) -> list[Path]:
    """The source files the package's compiled code is built from, in a fixed order."""
    sources = []
    for source in sorted(package.rglob("*.py")):
        parts = source.relative_to(package).parts
        text = source.read_text(encoding="utf-8", errors="replace")
        if parts[0] in COMPILED_LAYERS or "njit" in text or "leaderfollower._jit" in text:
            sources.append(source)
    return sources


def cache_folders(package: Path) -> list[Path]:
    """The folders where Numba caches the machine code of the package's modules, the package's own
    first: each source folder's ``__pycache__``, or with ``NUMBA_CACHE_DIR`` set, the folder Numba
    names after it there (``<folder name>_<sha1 of its absolute path>``)."""
    folders = sorted({source.parent for source in package.rglob("*.py")} | {package})
    folders.remove(package)
    folders.insert(0, package)
    root = os.environ.get("NUMBA_CACHE_DIR")
    if not root:
        return [folder / "__pycache__" for folder in folders]
    named = []
    for folder in folders:
        path = os.path.abspath(folder)
        named.append(Path(root) / f"{os.path.basename(path)}_{hashlib.sha1(path.encode()).hexdigest()}")
    return named


def drop_stale_cache(package: Path) -> bool:
    """Delete the package's Numba cache files if its compiled sources changed; returns whether it did."""
    digest = hashlib.sha256(b"OPENBLAS_CORETYPE=" + os.environ.get("OPENBLAS_CORETYPE", "").encode() + b"\0")
    for source in compiled_sources(package):
        digest.update(source.relative_to(package).as_posix().encode() + b"\0" + source.read_bytes())
    folders = cache_folders(package)
    stamp = folders[0] / STAMP
    try:
        if stamp.read_text(encoding="ascii") == digest.hexdigest():
            return False
    except OSError:
        pass
    try:
        for stale in chain.from_iterable(chain(f.glob("*.nbi"), f.glob("*.nbc")) for f in folders):
            stale.unlink(missing_ok=True)
        folders[0].mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest.hexdigest(), encoding="ascii")
    except OSError:  # a read-only installation: Numba caches elsewhere, and sources cannot change
        return False
    return True
