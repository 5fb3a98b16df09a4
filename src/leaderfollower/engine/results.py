"""The outcome of a simulation: the arrays of the documented ``results.npz`` contract.

Contract (robots in the scenario file's order, T samples, N robots):
``t`` (T,); ``names`` (N,); ``x, y, theta, v, omega, rho`` (T, N); ``e`` (T, N, 3) as
``[e_theta, e_x, e_y]``; ``eta_tilde`` (T, N, 2); ``tau`` (T, N, 2) wheel torques (zeros for the
kinematic controller); ``theta_hat`` (T, N, 3) (NaN unless adaptive); ``reference`` (T, 5) as
``x_r, y_r, theta_r, v_r, omega_r``. Also stored: ``leaders`` (N,), ``params`` (N, 3) the true
``m1, m2, c``, and ``meta``, a JSON string with the scenario name, controller, status and solver
statistics.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leaderfollower._jit import jit
from leaderfollower.engine.outputs import atomic_write

SETTLE_TOLERANCE = 1e-3
"""Default ``|e|`` below which a robot counts as settled (and a run as converged); a scenario's
``[output] settle_tolerance`` sets its own."""

ARRAYS = (
    "t", "names", "leaders", "x", "y", "theta", "v", "omega", "rho",
    "e", "eta_tilde", "tau", "theta_hat", "reference", "params",
)  # fmt: skip


@dataclass(frozen=True)
class Result:
    """Sampled trajectories of one run plus how the run ended and what it cost."""

    scenario_name: str
    controller: str
    t: np.ndarray
    names: np.ndarray
    leaders: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    rho: np.ndarray
    e: np.ndarray
    eta_tilde: np.ndarray
    tau: np.ndarray
    theta_hat: np.ndarray
    reference: np.ndarray
    params: np.ndarray
    status: str = "finished"  # finished | diverged | failed
    message: str = ""
    solver: dict[str, Any] = field(default_factory=dict)
    settle_tolerance: float = SETTLE_TOLERANCE
    robot_loop: dict[str, Any] | None = None  # the [robot_loop] settings of a sampled-data run
    coordinates: str = "body"  # [model] coordinates: what the dynamics' velocity was (body | wheels)
    physics: dict[str, Any] | None = None  # a run in a physics engine: its settings and what it found (slip)

    @property
    def ok(self) -> bool:
        return self.status == "finished"

    @property
    def error_norm(self) -> np.ndarray:
        """``|e_i(t)|``, shape (T, N)."""
        return np.linalg.norm(self.e, axis=-1)

    @property
    def velocity_error_norm(self) -> np.ndarray:
        """``|η̃_i(t)|``, shape (T, N)."""
        return np.linalg.norm(self.eta_tilde, axis=-1)

    @property
    def parameter_error_norm(self) -> np.ndarray:
        """``|Θ̃_i(t)| = |Θ̂_i - Θ_i|``, shape (T, N) (NaN unless adaptive)."""
        return np.linalg.norm(self.theta_hat - self.params[None, :, :], axis=-1)

    @property
    def torque_norm(self) -> np.ndarray:
        """``|τ_i(t)|``, shape (T, N)."""
        return np.linalg.norm(self.tau, axis=-1)

    def outcome(self) -> dict[str, np.ndarray]:
        """Per-robot final ``|e|``, settling time (NaN: never), peak ``|τ|``, final ``|Θ̃|``."""
        return outcome(self.t, self.e, self.tau, self.theta_hat, self.params, self.ok, self.settle_tolerance)

    def summary(self) -> dict[str, Any]:
        """Per-robot final errors, peak torque and settling time, the closest approach of any two
        robots, and the solver's statistics."""
        adaptive = self.controller == "adaptive"
        values = self.outcome()
        n = len(self.names)
        final_eta_tilde = np.linalg.norm(self.eta_tilde[-1], axis=-1) if self.t.size else np.full(n, np.nan)
        robots = []
        for i, name in enumerate(self.names.tolist()):
            robots.append({
                "name": name,
                "leader": str(self.leaders[i]),
                "final_e": _number(values["final_e"][i]),
                "final_eta_tilde": _number(final_eta_tilde[i]),
                "final_theta_tilde": _number(values["final_theta_tilde"][i]) if adaptive else None,
                "peak_tau": _number(values["peak_tau"][i]),
                "settle_time": _number(values["settle_time"][i]),
            })  # fmt: skip
        return {
            "scenario": self.scenario_name,
            "controller": self.controller,
            "coordinates": self.coordinates,
            "status": self.status,
            "message": self.message,
            "t_final": _number(self.t[-1]) if self.t.size else None,
            "settle_tolerance": self.settle_tolerance,
            "min_separation": self.min_separation(),
            "robots": robots,
            "solver": dict(self.solver),
            **({"physics": dict(self.physics)} if self.physics is not None else {}),
        }

    def min_separation(self) -> dict[str, Any] | None:
        """The smallest distance between any two robots over the samples, ``{"distance", "time",
        "pair"}`` (None for a single robot or no finite samples)."""
        if len(self.names) < 2 or self.t.size == 0:
            return None
        distance, sample, first, second = closest_approach(
            np.ascontiguousarray(self.x, dtype=float), np.ascontiguousarray(self.y, dtype=float)
        )
        if sample < 0:
            return None
        return {
            "distance": _number(distance),
            "time": _number(self.t[sample]),
            "pair": [str(self.names[first]), str(self.names[second])],
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the ``.npz`` contract; the file appears complete or not at all."""
        path = Path(path)
        meta = {
            "scenario": self.scenario_name,
            "controller": self.controller,
            "status": self.status,
            "message": self.message,
            "solver": self.solver,
            "settle_tolerance": self.settle_tolerance,
            "coordinates": self.coordinates,
        }
        if self.robot_loop is not None:
            meta["robot_loop"] = self.robot_loop
        if self.physics is not None:
            meta["physics"] = self.physics
        arrays = {name: getattr(self, name) for name in ARRAYS}
        arrays["names"] = np.asarray(self.names, dtype=str)
        arrays["leaders"] = np.asarray(self.leaders, dtype=str)
        return atomic_write(path, lambda stream: np.savez(stream, meta=np.asarray(json.dumps(meta)), **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Result:
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            arrays = {name: data[name] for name in ARRAYS}
        return cls(
            scenario_name=meta["scenario"],
            controller=meta["controller"],
            status=meta["status"],
            message=meta["message"],
            solver=meta["solver"],
            settle_tolerance=float(meta.get("settle_tolerance", SETTLE_TOLERANCE)),
            robot_loop=meta.get("robot_loop"),
            coordinates=str(meta.get("coordinates", "body")),
            physics=meta.get("physics"),
            **arrays,
        )


def outcome(
    t: np.ndarray,
    e: np.ndarray,
    tau: np.ndarray,
    theta_hat: np.ndarray,
    params: np.ndarray,
    ok: bool,
    tolerance: float = SETTLE_TOLERANCE,
) -> dict[str, np.ndarray]:
    """Per-robot final ``|e|``, settling time (NaN: never), peak ``|τ|`` and final ``|Θ̃|``.

    The settling time is the first sample time from which ``|e|`` stays below ``tolerance``
    (NaN unless ``ok``); ``initial_distance`` is max_i |e_i(0)|. One compiled pass over the samples
    serves single runs and Monte-Carlo rows alike, so both give the same numbers to the last bit.
    """
    n = e.shape[1]
    final_e, settle, peak_tau, final_theta_tilde = (np.empty(n) for _ in range(4))
    distance = _outcome(
        t, e, tau, theta_hat, params, tolerance if ok else -1.0, final_e, settle, peak_tau, final_theta_tilde
    )
    return {
        "final_e": final_e,
        "settle_time": settle,
        "peak_tau": peak_tau,
        "final_theta_tilde": final_theta_tilde,
        "initial_distance": np.array(distance),
    }


@jit(inline=True)
def accumulate_outcome(
    final_e: float, settle: float, peak_tau: float, norm_e: float, norm_tau: float, t: float, tolerance: float
) -> tuple[float, float, float]:
    """One sample's share of a robot's outcome, samples taken in time order: ``|e|`` at the last
    sample, the time from which ``|e|`` stays below ``tolerance`` (a sample above it, or NaN,
    restarts the clock; NaN: not settled) and the largest ``|τ|``. The one reduction of the
    outcomes: :func:`outcome` runs it over stored samples, the ensemble's lanes as they sample."""
    settled = norm_e < tolerance
    since = t if np.isnan(settle) else settle
    return norm_e, (since if settled else np.nan), max(peak_tau, norm_tau)


@jit
def _outcome(t, e, tau, theta_hat, params, tolerance, final_e, settle, peak_tau, final_theta_tilde) -> float:
    samples, robots = e.shape[0], e.shape[1]
    distance = 0.0
    for i in range(robots):
        last_e, since, peak = np.nan, np.nan, 0.0
        for k in range(samples):
            norm = np.sqrt(e[k, i, 0] ** 2 + e[k, i, 1] ** 2 + e[k, i, 2] ** 2)
            if k == 0:
                distance = max(distance, norm)
            norm_tau = np.sqrt(tau[k, i, 0] ** 2 + tau[k, i, 1] ** 2)
            last_e, since, peak = accumulate_outcome(last_e, since, peak, norm, norm_tau, t[k], tolerance)
        final_e[i], settle[i], peak_tau[i] = last_e, since, peak
        last = theta_hat[samples - 1, i]
        final_theta_tilde[i] = np.sqrt(
            (last[0] - params[i, 0]) ** 2 + (last[1] - params[i, 1]) ** 2 + (last[2] - params[i, 2]) ** 2
        )
    return distance


@jit
def closest_approach(x: np.ndarray, y: np.ndarray) -> tuple[float, int, int, int]:
    """``(distance, sample, i, j)``: the closest two robots over all samples of the positions
    ``x, y`` (T, N), ``i < j``; sample -1 when no pair is finite. At each sample a sweep over the
    robots sorted by x stops as soon as the x-gap exceeds the closest distance found; it starts
    from the distance, at this sample, of the previous sample's closest pair, which robots keep
    for many samples, so a sample costs about O(N log N) rather than O(N²)."""
    samples, robots = x.shape
    best, best_k, best_i, best_j = np.inf, -1, -1, -1
    pair_i, pair_j = 0, 1
    for k in range(samples):
        bound = np.hypot(x[k, pair_i] - x[k, pair_j], y[k, pair_i] - y[k, pair_j])
        if not bound < np.inf:  # NaN or inf: no finite bound to start from
            bound = np.inf
        order = np.argsort(x[k])
        for a in range(robots):
            i = order[a]
            for b in range(a + 1, robots):
                j = order[b]
                if x[k, j] - x[k, i] >= bound:
                    break
                d = np.hypot(x[k, i] - x[k, j], y[k, i] - y[k, j])
                if d < bound:
                    bound, pair_i, pair_j = d, min(i, j), max(i, j)
        if bound < best:
            best, best_k, best_i, best_j = bound, k, pair_i, pair_j
    return best, best_k, best_i, best_j


def _number(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON; the file appears complete or not at all."""
    return atomic_write(path, (json.dumps(data, indent=2, allow_nan=False) + "\n").encode("utf-8"))
