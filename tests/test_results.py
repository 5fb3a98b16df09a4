"""The results contract: settling times, summaries and the .npz round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from leaderfollower import simulate
from leaderfollower.engine.results import SETTLE_TOLERANCE, Result, outcome


def test_settle_time_is_the_first_time_from_which_the_error_stays_small():
    t = np.arange(8.0)
    e = np.zeros((8, 3, 3))
    e[:, 0, 0] = [1, 1e-4, 1, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4]  # dips early, settles at t = 3
    e[:, 1, 1] = [1, 1, 1, 1, 1, 1, 1, 1e-4]  # settles at the last sample
    e[:, 2, 2] = [1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1]  # leaves at the end: never
    tau = np.zeros((8, 3, 2))
    tau[2, 1] = (3.0, 4.0)
    theta_hat = np.ones((8, 3, 3))
    values = outcome(t, e, tau, theta_hat, np.zeros((3, 3)), ok=True)
    np.testing.assert_array_equal(values["settle_time"][:2], [3.0, 7.0])
    assert np.isnan(values["settle_time"][2])
    np.testing.assert_array_equal(values["final_e"], [1e-4, 1e-4, 1.0])
    np.testing.assert_array_equal(values["peak_tau"], [0.0, 5.0, 0.0])
    np.testing.assert_allclose(values["final_theta_tilde"], np.sqrt(3.0))
    assert float(values["initial_distance"]) == 1.0
    # A run that did not finish has no settling time, however small its last errors.
    assert np.isnan(outcome(t, e, tau, theta_hat, np.zeros((3, 3)), ok=False)["settle_time"]).all()


def test_npz_round_trip_keeps_every_array_and_the_metadata(paper, tmp_path):
    result = simulate(paper("paper-pe-adaptive"))
    path = result.save(tmp_path / "results.npz")
    again = Result.load(path)
    for name in (
        "t",
        "x",
        "y",
        "theta",
        "v",
        "omega",
        "rho",
        "e",
        "eta_tilde",
        "tau",
        "theta_hat",
        "reference",
        "params",
    ):
        np.testing.assert_array_equal(getattr(again, name), getattr(result, name), err_msg=name)
    assert again.names.tolist() == ["R1", "R2", "R3", "R4"]
    assert again.leaders.tolist() == ["reference", "R1", "R2", "R3"]
    assert again.summary() == result.summary()
    assert not list(tmp_path.glob("*.partial"))


def test_summary_numbers_agree_with_the_arrays(paper):
    result = simulate(paper("paper-pe-dynamic"))
    summary = json.loads(json.dumps(result.summary()))  # JSON-serialisable as it is
    for i, robot in enumerate(summary["robots"]):
        assert robot["final_e"] == pytest.approx(np.linalg.norm(result.e[-1, i]), rel=1e-12)
        assert robot["peak_tau"] == pytest.approx(np.linalg.norm(result.tau[:, i], axis=-1).max(), rel=1e-12)
        below = np.linalg.norm(result.e[:, i], axis=-1) < SETTLE_TOLERANCE
        first = result.t[np.flatnonzero(~below)[-1] + 1]
        assert robot["settle_time"] == first
        assert robot["final_theta_tilde"] is None
    assert summary["solver"]["engine"] == "compiled" and summary["solver"]["accepted"] > 0
