"""Which scenario features each engine implements, in one table, and the checks that use it.

A scenario is described by its features (:func:`scenario_features`): which DOP853 (``[solver]
engine``), the controller, the law of ρ, the coordinates, the kind of reference, whether a robot
loop samples the controllers and how it integrates the plant between samples. Each engine
declares, in ``ENGINE_FEATURES``, the values it implements of each feature; a feature it does not
list, or a value it does not list for it, is not implemented. :func:`check` refuses such a
scenario with a :class:`~leaderfollower.errors.ScenarioError` (exit 2) that names the field, its
value and the engine; :func:`choose` takes the first engine of a list that implements all of it,
and says so in one line when that is not the first one asked for. Nothing is dropped silently.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

from leaderfollower.errors import ScenarioError
from leaderfollower.scenario.types import CONTROLLERS, COORDINATES, PLANT_INTEGRATORS, Scenario

RHO_MODES = ("leader", "forwarded", "minimum")
REFERENCES = ("expression", "vanishing", "setpoint", "table")


class Feature(NamedTuple):
    """One feature of a scenario: its name (a key of ``ENGINE_FEATURES``' tables), the field that
    sets it (as in the scenario file) and its value."""

    name: str
    field: str
    value: str


def scenario_features(scenario: Scenario) -> dict[str, Feature]:
    """The features of ``scenario`` every engine must implement to run it, by name."""
    loop = scenario.robot_loop
    features = (
        Feature("solver", "solver.engine", scenario.solver.engine),
        Feature("controller", "controller", scenario.controller),
        Feature("rho_mode", "excitation.rho_mode", scenario.excitation.rho_mode),
        Feature("coordinates", "model.coordinates", scenario.model.coordinates),
        Feature("reference", "reference.kind", scenario.reference.kind),
        Feature("robot_loop", "robot_loop", "none" if loop is None else "sampled"),
        Feature("plant_integrator", "robot_loop.plant_integrator", "none" if loop is None else loop.plant_integrator),
    )
    return {feature.name: feature for feature in features}


_CONTINUOUS = {
    "solver": ("compiled",),
    "controller": CONTROLLERS,
    "rho_mode": RHO_MODES,
    "coordinates": COORDINATES,
    "reference": REFERENCES,
    "robot_loop": ("none",),
    "plant_integrator": ("none",),
}

ENGINE_FEATURES: dict[str, dict[str, tuple[str, ...]]] = {
    # engine/dop853.py: the closed loop (core/closedloop.py) under the compiled DOP853.
    "compiled": _CONTINUOUS,
    # SciPy's own DOP853 on the same compiled vector field.
    "scipy": {**_CONTINUOUS, "solver": ("scipy",)},
    # engine/ensemble.py: many runs of a study side by side in SIMD lanes, the same closed loop.
    "ensemble": _CONTINUOUS,
    # engine/sampled.py: controllers at a fixed rate (core/discrete.py), the plant between samples.
    "sampled": {**_CONTINUOUS, "robot_loop": ("sampled",), "plant_integrator": PLANT_INTEGRATORS},
}
"""For each engine, the values it implements of each feature of :func:`scenario_features`."""


def unsupported(engine: str, scenario: Scenario) -> Feature | None:
    """The first feature of ``scenario`` that ``engine`` does not implement, or None."""
    declared = ENGINE_FEATURES[engine]
    for feature in scenario_features(scenario).values():
        if feature.value not in declared.get(feature.name, ()):
            return feature
    return None


def check(engine: str, scenario: Scenario) -> None:
    """Refuse (ScenarioError, exit 2) a scenario that uses a feature ``engine`` does not implement."""
    feature = unsupported(engine, scenario)
    if feature is not None:
        raise ScenarioError(
            feature.field,
            f"{feature.value!r} is not implemented by the {engine} engine ({_implemented_by(feature)})",
            source=f"scenario '{scenario.name}'",
        )


def _implemented_by(feature: Feature) -> str:
    engines = [e for e, declared in ENGINE_FEATURES.items() if feature.value in declared.get(feature.name, ())]
    return f"implemented by: {', '.join(engines)}" if engines else "no engine implements it"


def choose(scenario: Scenario, engines: Sequence[str], notice: Callable[[str], None]) -> str:
    """The first of ``engines`` that implements every feature of ``scenario``; when it is not the
    first, ``notice`` gets one line saying which feature moved the scenario and to which engine.
    Refuses (as :func:`check`) when none of them does."""
    for engine in engines:
        if unsupported(engine, scenario) is None:
            if engine != engines[0]:
                feature = unsupported(engines[0], scenario)
                notice(
                    f"{feature.field} = {feature.value!r} is not implemented by the {engines[0]} engine: "
                    f"running on the {engine} engine"
                )
            return engine
    check(engines[0], scenario)
    raise AssertionError(f"{engines[0]} both refuses and accepts the scenario")
