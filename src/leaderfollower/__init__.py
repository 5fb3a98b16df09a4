"""leaderfollower: adaptive leader-follower formation control of nonholonomic mobile robots.

The controller of Maghenem, Loría & Panteley for N unicycles with Lagrangian dynamics and unknown
inertial parameters, in a spanning tree behind a virtual reference vehicle. Typical use::

    import leaderfollower as lf
    scenario = lf.load_scenario("scenarios/paper-pe-adaptive.toml")
    result = lf.simulate(scenario)
    result.save("results.npz")
"""

from pathlib import Path as _Path

from ._compiled_cache import drop_stale_cache as _drop_stale_cache
from .errors import InputError, NumericalFailure, ScenarioError
from .results import Result
from .scenario import (
    Excitation,
    ExpressionReference,
    Gains,
    InitialState,
    MonteCarlo,
    Output,
    Params,
    Robot,
    Scenario,
    SetpointReference,
    Solver,
    TableReference,
    VanishingReference,
)
from .scenario_file import load_scenario, scenario_from_dict
from .simulation import simulate

# Numba loads cached machine code at a function's first call, not at import: drop it here if any
# source changed since it was compiled (see _compiled_cache).
_drop_stale_cache(_Path(__file__).parent)

__version__ = "0.1.0"

__all__ = [
    "Excitation",
    "ExpressionReference",
    "Gains",
    "InitialState",
    "InputError",
    "MonteCarlo",
    "NumericalFailure",
    "Output",
    "Params",
    "Result",
    "Robot",
    "Scenario",
    "ScenarioError",
    "SetpointReference",
    "Solver",
    "TableReference",
    "VanishingReference",
    "load_scenario",
    "scenario_from_dict",
    "simulate",
]
