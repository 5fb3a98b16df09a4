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

SETTLE_TOLERANCE = 1e-3
"""``|e|`` below which a robot counts as settled (and a run as converged)."""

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

    def settle_times(self, tolerance: float = SETTLE_TOLERANCE) -> list[float | None]:
        """Per robot, the first sample time after which ``|e|`` stays below ``tolerance``."""
        return [
            None if time is None else float(time)
            for time in settle_times(self.t, self.error_norm, tolerance if self.ok else -1.0)
        ]

    def summary(self) -> dict[str, Any]:
        """Per-robot final errors, peak torque and settling time, and the solver's statistics."""
        final = -1
        adaptive = self.controller == "adaptive"
        settle = self.settle_times()
        robots = []
        for i, name in enumerate(self.names.tolist()):
            robots.append({
                "name": name,
                "leader": str(self.leaders[i]),
                "final_e": _number(self.error_norm[final, i]),
                "final_eta_tilde": _number(self.velocity_error_norm[final, i]),
                "final_theta_tilde": _number(self.parameter_error_norm[final, i]) if adaptive else None,
                "peak_tau": _number(np.max(self.torque_norm[:, i])),
                "settle_time": settle[i],
            })  # fmt: skip
        return {
            "scenario": self.scenario_name,
            "controller": self.controller,
            "status": self.status,
            "message": self.message,
            "t_final": _number(self.t[final]),
            "settle_tolerance": SETTLE_TOLERANCE,
            "robots": robots,
            "solver": dict(self.solver),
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
        }
        arrays = {name: getattr(self, name) for name in ARRAYS}
        arrays["names"] = np.asarray(self.names, dtype=str)
        arrays["leaders"] = np.asarray(self.leaders, dtype=str)
        partial = path.with_name(path.name + ".partial")
        with open(partial, "wb") as stream:
            np.savez(stream, meta=np.asarray(json.dumps(meta)), **arrays)
        os.replace(partial, path)
        return path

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
            **arrays,
        )


def settle_times(t: np.ndarray, error_norm: np.ndarray, tolerance: float) -> list[float | None]:
    """Per column of ``error_norm`` (T, N): the first ``t`` from which it stays below ``tolerance``.

    ``None`` where the last sample is not below the tolerance.
    """
    below = error_norm < tolerance
    times: list[float | None] = []
    for i in range(error_norm.shape[1]):
        if not below[-1, i]:
            times.append(None)
            continue
        above = np.flatnonzero(~below[:, i])
        times.append(float(t[0] if above.size == 0 else t[above[-1] + 1]))
    return times


def _number(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON; the file appears complete or not at all."""
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(partial, path)
    return path
