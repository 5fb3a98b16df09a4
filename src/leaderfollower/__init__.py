"""leaderfollower: adaptive leader-follower formation control of nonholonomic mobile robots.

The controller of Maghenem, Loría & Panteley for N unicycles with Lagrangian dynamics and unknown
inertial parameters, in a spanning tree behind a virtual reference vehicle. Typical use::

    import leaderfollower as lf
    scenario = lf.load_scenario("scenarios/paper-pe-adaptive.toml")
    result = lf.simulate(scenario)
    result.save("results.npz")

The package is layered (see ``docs/architecture.md``): ``signals`` and ``core`` (the paper's
equations), ``scenario``, ``engine``, ``robot``, ``studies``, ``views`` and the ``cli``. The names
below are loaded on first use, so ``import leaderfollower.core.control`` pulls in neither SciPy's
integrators nor Matplotlib.
"""

from importlib import import_module as _import_module
from pathlib import Path as _Path

from leaderfollower.engine._compiled_cache import drop_stale_cache as _drop_stale_cache

# Numba loads cached machine code at a function's first call, not at import: drop it here if any
# source changed since it was compiled (see engine/_compiled_cache.py).
_drop_stale_cache(_Path(__file__).parent)

__version__ = "0.1.0"

_EXPORTS = {
    "InputError": "leaderfollower.errors",
    "NumericalFailure": "leaderfollower.errors",
    "ScenarioError": "leaderfollower.errors",
    "Result": "leaderfollower.engine.results",
    "simulate": "leaderfollower.engine.simulation",
    "load_scenario": "leaderfollower.scenario.toml",
    "scenario_from_dict": "leaderfollower.scenario.toml",
    **dict.fromkeys(
        (
            "Excitation",
            "ExpressionReference",
            "Gains",
            "InitialState",
            "MonteCarlo",
            "Output",
            "Params",
            "Robot",
            "Scenario",
            "SetpointReference",
            "Solver",
            "TableReference",
            "VanishingReference",
        ),
        "leaderfollower.scenario.types",
    ),
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    """Load an exported name from its layer on first use (PEP 562)."""
    if name not in _EXPORTS:
        raise AttributeError(f"module 'leaderfollower' has no attribute {name!r}")
    value = getattr(_import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
