"""Editing one source file must not leave stale compiled code from another one behind."""

from __future__ import annotations

import shutil

from leaderfollower.engine._compiled_cache import STAMP, drop_stale_cache


def test_cache_is_dropped_when_any_source_changes(tmp_path):
    package = tmp_path / "pkg"
    (package / "__pycache__").mkdir(parents=True)
    (package / "control.py").write_text("def law(): return 1\n")
    (package / "closedloop.py").write_text("from control import law\n")
    cached = package / "__pycache__" / "closedloop.fleet_rhs-1.py311.nbi"
    cached.write_bytes(b"index")
    assert drop_stale_cache(package)  # first sight: no stamp, so nothing cached is trusted
    assert not cached.exists() and (package / "__pycache__" / STAMP).exists()
    cached.write_bytes(b"index")
    assert not drop_stale_cache(package)  # unchanged sources keep the cache
    assert cached.exists()
    (package / "control.py").write_text("def law(): return 2\n")  # edit the *called* module
    assert drop_stale_cache(package)
    assert not cached.exists()
    shutil.rmtree(package / "__pycache__")
    assert drop_stale_cache(package)  # a missing cache folder is created, not an error


def test_an_edit_in_one_layer_drops_the_cache_of_every_layer(tmp_path):
    package = tmp_path / "pkg"
    for layer in ("core", "engine"):
        (package / layer / "__pycache__").mkdir(parents=True)
    (package / "core" / "control.py").write_text("def law(): return 1\n")
    (package / "engine" / "dop853.py").write_text("from core.control import law\n")
    drop_stale_cache(package)
    cached = package / "engine" / "__pycache__" / "dop853.integrate-1.py311.nbc"
    cached.write_bytes(b"machine code")
    assert not drop_stale_cache(package)
    (package / "core" / "control.py").write_text("def law(): return 2\n")
    assert drop_stale_cache(package)
    assert not cached.exists()
