"""The closed loop's vectorisable sincos agrees with NumPy's sin and cos to about 1 ulp."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from leaderfollower.signals.trig import REDUCTION_LIMIT, sincos


@njit(cache=False)
def _many(x, s, c):
    for i in range(x.size):
        s[i], c[i] = sincos(x[i])


def _ulps(got: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """|got - expected| in units of the last place of the expected value."""
    return np.abs(got - expected) / np.spacing(np.maximum(np.abs(expected), np.finfo(float).tiny))


@pytest.mark.parametrize("half_width", [4.0, 100.0, 1e4, 2e6, REDUCTION_LIMIT])
def test_sincos_within_two_ulp_of_numpy_on_a_dense_grid(half_width):
    x = np.linspace(-half_width, half_width, 400_001)
    x = np.concatenate([x, np.arange(-40, 41) * (np.pi / 4)])  # quadrant boundaries and octants
    s, c = np.empty_like(x), np.empty_like(x)
    _many(x, s, c)
    assert _ulps(s, np.sin(x)).max() <= 2.0
    assert _ulps(c, np.cos(x)).max() <= 2.0
    assert np.median(_ulps(s, np.sin(x))) <= 0.5  # most values correctly rounded


def test_sincos_at_large_arguments_and_special_values():
    rng = np.random.default_rng(0)
    x = rng.uniform(-REDUCTION_LIMIT, REDUCTION_LIMIT, 100_000)
    s, c = np.empty_like(x), np.empty_like(x)
    _many(x, s, c)
    # absolute error: near the zeros of sin and cos the relative error of any double
    # reduction is larger; 2 ulp of 1 is what a 1-ulp result amounts to
    assert np.abs(s - np.sin(x)).max() <= 2 * np.spacing(1.0)
    assert np.abs(c - np.cos(x)).max() <= 2 * np.spacing(1.0)
    special = np.array([0.0, -0.0, 1e-300, -1e-300, 1e-8, np.inf, np.nan])
    s, c = np.empty_like(special), np.empty_like(special)
    _many(special, s, c)
    assert s[0] == 0.0 and c[0] == 1.0 and s[2] == 1e-300 and s[4] == np.sin(1e-8) and c[4] == np.cos(1e-8)
    assert np.isnan(s[5]) and np.isnan(c[5]) and np.isnan(s[6]) and np.isnan(c[6])


def test_sincos_beyond_the_exact_reduction_errs_by_at_most_half_an_ulp_of_the_argument():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1.0, 1.0, 100_000) * np.logspace(np.log10(REDUCTION_LIMIT), 15, 100_000)
    s, c = np.empty_like(x), np.empty_like(x)
    _many(x, s, c)
    bound = 2 * np.spacing(1.0) + 0.5 * np.spacing(np.abs(x))
    assert np.all(np.abs(s - np.sin(x)) <= bound)
    assert np.all(np.abs(c - np.cos(x)) <= bound)
