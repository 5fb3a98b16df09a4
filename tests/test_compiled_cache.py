"""Editing one source file must not leave stale compiled code from another one behind."""

from __future__ import annotations

import shutil

from leaderfollower.engine._compiled_cache import STAMP, drop_stale_cache


def test_cache_is_dropped_when_any_compiled_source_changes(tmp_path):
    package = tmp_path / "pkg"
    (package / "core" / "__pycache__").mkdir(parents=True)
    (package / "core" / "control.py").write_text("def law(): return 1\n")
    (package / "core" / "closedloop.py").write_text("from control import law\n")
    cached = package / "core" / "__pycache__" / "closedloop.fleet_rhs-1.py311.nbi"
    cached.write_bytes(b"index")
    assert drop_stale_cache(package)  # first sight: no stamp, so nothing cached is trusted
    assert not cached.exists() and (package / "__pycache__" / STAMP).exists()
    cached.write_bytes(b"index")
    assert not drop_stale_cache(package)  # unchanged sources keep the cache
    assert cached.exists()
    (package / "core" / "control.py").write_text("def law(): return 2\n")  # edit the *called* module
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


def test_another_openblas_kernel_choice_drops_the_cache(tmp_path, monkeypatch):
    """The lanes compile OpenBLAS's summation order in: kernels cached under one
    ``OPENBLAS_CORETYPE`` must not run under another."""
    package = tmp_path / "pkg"
    (package / "engine" / "__pycache__").mkdir(parents=True)
    (package / "engine" / "openblas.py").write_text("HASWELL_ORDER = True\n")
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    drop_stale_cache(package)
    cached = package / "engine" / "__pycache__" / "openblas.gemv_lanes-51.py311.nbc"
    cached.write_bytes(b"machine code")
    assert not drop_stale_cache(package)
    monkeypatch.setenv("OPENBLAS_CORETYPE", "SkylakeX")
    assert drop_stale_cache(package)
    assert not cached.exists()
    monkeypatch.delenv("OPENBLAS_CORETYPE")
    assert drop_stale_cache(package)


def test_an_edit_outside_the_compiled_layers_keeps_the_cache(tmp_path):
    """A figure's or the command line's source compiles nothing: editing it keeps the machine code,
    while a module elsewhere that compiles a function counts as compiled code."""
    package = tmp_path / "pkg"
    for layer in ("core", "views", "studies"):
        (package / layer / "__pycache__").mkdir(parents=True)
    (package / "core" / "control.py").write_text("def law(): return 1\n")
    (package / "views" / "plots.py").write_text('"""Figures."""\n')
    (package / "studies" / "pe.py").write_text("from numba import njit\n")
    drop_stale_cache(package)
    cached = package / "core" / "__pycache__" / "control.law-1.py311.nbc"
    cached.write_bytes(b"machine code")
    (package / "views" / "plots.py").write_text('"""Figures, edited."""\n')
    assert not drop_stale_cache(package) and cached.exists()
    (package / "studies" / "pe.py").write_text("from numba import njit  # edited\n")
    assert drop_stale_cache(package) and not cached.exists()


def test_the_check_looks_where_numba_cache_dir_puts_the_cache(tmp_path, monkeypatch):
    """With NUMBA_CACHE_DIR, the machine code of an edited layer is dropped there (where a real
    cached function of the package is found), not only beside the sources."""
    import hashlib
    import os

    from numba import njit

    package = tmp_path / "src" / "pkg"
    (package / "core").mkdir(parents=True)
    (package / "core" / "control.py").write_text("def law(): return 1\n")
    elsewhere = tmp_path / "numba-cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(elsewhere))
    monkeypatch.setattr("numba.config.CACHE_DIR", str(elsewhere))
    drop_stale_cache(package)
    assert not (package / "__pycache__").exists()
    # where Numba itself puts a cached function of pkg/core: compile one there and look
    (package / "core" / "law.py").write_text("def law(x):\n    return x + 1\n")
    namespace = {}
    exec(compile((package / "core" / "law.py").read_text(), str(package / "core" / "law.py"), "exec"), namespace)
    assert njit(cache=True)(namespace["law"])(1) == 2
    cached = list(elsewhere.rglob("*.nbi"))
    folder = os.path.abspath(package / "core")
    assert cached and {c.parent.name for c in cached} == {f"core_{hashlib.sha1(folder.encode()).hexdigest()}"}
    assert drop_stale_cache(package)  # law.py is new: the sources changed
    assert not list(elsewhere.rglob("*.nbi"))
