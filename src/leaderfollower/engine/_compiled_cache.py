"""Keep Numba's on-disk cache honest across modules.

Numba keys a cached compiled function on the file that defines it, so ``fleet_rhs`` in
closedloop.py would keep running an old ``control.error_rates`` after control.py was edited: a
researcher changing a control law would silently simulate the previous one. At import, this
compares a hash of every source file of the package (all its subpackages) with the one the cache
was built from, and drops the cached machine code of every subpackage when they differ, so it is
recompiled from the current sources.
"""

from __future__ import annotations

import hashlib
from itertools import chain
from pathlib import Path

STAMP = "compiled-from.sha256"


def drop_stale_cache(package: Path) -> bool:
    """Delete the package's Numba cache files if its sources changed; returns whether it did."""
    digest = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        digest.update(source.relative_to(package).as_posix().encode() + b"\0" + source.read_bytes())
    cache = package / "__pycache__"
    stamp = cache / STAMP
    try:
        if stamp.read_text(encoding="ascii") == digest.hexdigest():
            return False
    except OSError:
        pass
    try:
        for stale in chain(package.rglob("__pycache__/*.nbi"), package.rglob("__pycache__/*.nbc")):
            stale.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest(), encoding="ascii")
    except OSError:  # a read-only installation: Numba caches elsewhere, and sources cannot change
        return False
    return True
