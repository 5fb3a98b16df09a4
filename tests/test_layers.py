"""The package is layered: no module imports from a layer above its own (docs/architecture.md).

Every module of the package is parsed with ``ast`` (no import is executed); each import of
``leaderfollower.<layer>`` is checked against the table below, and the two lowest layers may use
only the standard library and the third-party packages listed for them.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import leaderfollower

PACKAGE = Path(leaderfollower.__file__).parent

# What each layer may import from the package, besides itself, ``errors`` and ``_jit`` (the decorator
# of compiled code), which import nothing of the package and may be imported by every layer.
BELOW = {
    "signals": set(),
    "core": {"signals"},
    # The scenario validates its formation tree with core.graph, bounds its memory with the state
    # layout of core.layout and derives (m1, m2, c) from a robot's physical parameters with
    # core.physical; core never imports the scenario (engine/fleet.py converts).
    "scenario": {"signals", "core"},
    "engine": {"signals", "core", "scenario"},
    "robot": {"signals", "core", "scenario", "engine"},
    "studies": {"signals", "core", "scenario", "engine", "robot"},
    "views": {"signals", "core", "scenario", "engine", "robot", "studies"},
    "__init__": {"engine", "scenario"},
    "cli": {"signals", "core", "scenario", "engine", "robot", "studies", "views"},
    "errors": set(),
    "_jit": set(),
}
# Stricter rules for single modules: the controller object a robot imports alone.
MODULE_RULES = {"robot.controller": {"signals", "core"}}
# Third-party packages the lowest layers may use (everything else there must be the standard library).
THIRD_PARTY = {"signals": {"numpy", "scipy", "numba"}, "core": {"numpy", "numba"}}


def layer_of(module: str) -> str:
    """``core`` for ``leaderfollower.core.control``; ``cli`` for ``leaderfollower.cli``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source``, relative ones resolved."""
    found = []
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # ``from leaderfollower import views`` imports the layer views
            if target == "leaderfollower":
                found += [(node.lineno, f"leaderfollower.{alias.name}") for alias in node.names]
    return found


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """Every import of ``source`` (the module ``module``) that breaks the layering rules."""
    layer = layer_of(module)
    allowed = MODULE_RULES.get(module.removeprefix("leaderfollower."), BELOW[layer])
    problems = []
    for line, target in imported_modules(source, module, is_package):
        top = target.split(".")[0]
        if top == "leaderfollower":
            if target == "leaderfollower":
                continue
            other = layer_of(target)
            if other not in (layer, "errors", "_jit") and other not in allowed:
                problems.append(f"{module}:{line} imports {target} (layer {other}, above {layer})")
        elif layer in THIRD_PARTY and top not in sys.stdlib_module_names and top not in THIRD_PARTY[layer]:
            problems.append(f"{module}:{line} imports {target} (not allowed in {layer})")
    return problems


def package_modules() -> list[tuple[str, Path]]:
    modules = []
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules.append((".".join(("leaderfollower", *parts)), path))
    return modules


def test_every_module_imports_only_its_own_layer_and_those_below():
    modules = package_modules()
    assert len(modules) > 20 and {layer_of(name) for name, _ in modules} >= set(BELOW) - {"robot"}
    problems = []
    for module, path in modules:
        problems += violations(path.read_text(encoding="utf-8"), module, path.name == "__init__.py")
    assert problems == []


def test_every_layer_of_the_table_is_a_folder_of_the_package():
    """Every layer but the modules at the top of the package (the entry points, errors, _jit) is a folder."""
    for layer in BELOW:
        if layer not in ("__init__", "cli", "errors", "_jit"):
            assert (PACKAGE / layer / "__init__.py").is_file(), layer


def test_the_check_catches_an_upward_import():
    source = "import numpy as np\nfrom leaderfollower.views import plots\n"
    assert violations(source, "leaderfollower.core.control") == [
        "leaderfollower.core.control:2 imports leaderfollower.views (layer views, above core)"
    ]
    # relative imports are resolved before they are checked
    assert violations("from ..engine import dop853\n", "leaderfollower.core.control")
    assert violations("from .. import cli\n", "leaderfollower.studies.montecarlo")
    assert violations("import matplotlib.pyplot\n", "leaderfollower.core.model")
    assert violations("from leaderfollower.engine import simulation\n", "leaderfollower.robot.controller")
    assert not violations("from leaderfollower.engine import simulation\n", "leaderfollower.robot.loop")
    assert not violations("from leaderfollower.errors import ScenarioError\n", "leaderfollower.signals.reference")


def test_the_control_laws_import_without_a_display_stack_or_an_integrator():
    code = (
        "import sys, leaderfollower.core.control\n"
        "heavy = ('matplotlib', 'scipy.integrate', 'leaderfollower.engine.simulation')\n"
        "print(','.join(m for m in heavy if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip() == ""


def test_the_package_exports_its_names_lazily():
    for name in leaderfollower.__all__:
        assert getattr(leaderfollower, name) is not None, name
    assert {"simulate", "load_scenario", "Scenario", "Result", "ScenarioError"} <= set(dir(leaderfollower))
