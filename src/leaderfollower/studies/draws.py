"""The random initial conditions of a study's runs, each reproducible on its own.

Run ``k`` of a study with seed ``s`` draws its initial poses from ``numpy.random.default_rng([s, k])``:
:func:`run_scenario` rebuilds the scenario of one run, and ``simulate(run_scenario(...))`` gives the
same outcome as the study's row. :func:`unit_draws` draws many runs' numbers in one compiled pass,
the same numbers NumPy's generators give.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import uint64
from numpy.random.bit_generator import ISeedSequence

from leaderfollower._jit import jit
from leaderfollower.scenario.types import NAME_MAX, InitialState, MonteCarlo, Scenario


def run_generator(seed: int, run: int) -> np.random.Generator:
    """``numpy.random.default_rng([seed, run])``, the generator of run ``run``. Below 2**32 both
    numbers are one 32-bit word of the seed's entropy, which NumPy then takes as an array at
    a third of the cost of coercing the list (7 of 23 µs a run: the kinematic loop's runs take
    about 250)."""
    if 0 <= seed < 2**32 and 0 <= run < 2**32:
        entropy = np.array([seed, run], dtype=np.uint32)
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))
    return np.random.default_rng([seed, run])


# numpy.random.SeedSequence's constants (after M. E. O'Neill's seed_seq_fe, 32-bit words)
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_LEFT, _MIX_RIGHT = 0xCA01F9DD, 0x4973F715
_WORD = 0xFFFFFFFF
_POOL = 4  # SeedSequence's default pool: 128 bits


@jit(error_model="python")
def _seed_words(seed: int, runs: np.ndarray, out: np.ndarray) -> None:
    """``out[r] = SeedSequence([seed, runs[r]]).generate_state(4, np.uint64)``: the four words
    ``PCG64`` seeds itself from, for a whole batch of runs at once (``seed`` and each run below
    2**32, so one 32-bit word of entropy each). The hash of NumPy's SeedSequence, word for word:
    each run's pool is its two words and two zeros, each hashed; every pool word is then mixed
    with the hash of every other; the state is the pool, cycled and hashed again. 32-bit
    arithmetic in 64-bit words, masked."""
    word = uint64(_WORD)
    pool = np.empty(_POOL, dtype=np.uint64)
    for r in range(runs.size):
        multiplier = uint64(_INIT_A)
        for i in range(_POOL):
            value = uint64(seed) if i == 0 else (uint64(runs[r]) if i == 1 else uint64(0))
            value ^= multiplier
            multiplier = (multiplier * uint64(_MULT_A)) & word
            value = (value * multiplier) & word
            pool[i] = value ^ (value >> uint64(16))
        for source in range(_POOL):
            for target in range(_POOL):
                if source != target:
                    value = pool[source] ^ multiplier
                    multiplier = (multiplier * uint64(_MULT_A)) & word
                    value = (value * multiplier) & word
                    value ^= value >> uint64(16)
                    mixed = (uint64(_MIX_LEFT) * pool[target] - uint64(_MIX_RIGHT) * value) & word
                    pool[target] = mixed ^ (mixed >> uint64(16))
        multiplier = uint64(_INIT_B)
        for j in range(2 * out.shape[1]):  # little-endian pairs of 32-bit words
            value = pool[j % _POOL] ^ multiplier
            multiplier = (multiplier * uint64(_MULT_B)) & word
            value = (value * multiplier) & word
            value ^= value >> uint64(16)
            if j % 2 == 0:
                out[r, j // 2] = value
            else:
                out[r, j // 2] |= value << uint64(32)


class _SeedWords(ISeedSequence):
    """A seed sequence whose words were computed beforehand (by :func:`_seed_words`): what
    ``PCG64`` asks of it in its constructor, and nothing else."""

    __slots__ = ("words",)

    def __init__(self, words: np.ndarray) -> None:
        self.words = words

    def generate_state(self, n_words: int, dtype: Any = np.uint32) -> np.ndarray:
        if n_words != self.words.size or np.dtype(dtype) != np.uint64:
            raise ValueError(f"these seed words are {self.words.size} uint64, not {n_words} {np.dtype(dtype)}")
        return self.words


def _batch_unit_draws(seed: int, runs: Sequence[int], count: int) -> np.ndarray:
    """:func:`unit_draws` for ``seed`` and ``runs`` below 2**32: the seed words of the whole
    batch at once, then each run's ``PCG64`` from its words, and NumPy's uniform law on its raw
    words (``-1 + 2 · (raw >> 11) · 2**-53``, as ``Generator.uniform`` computes it)."""
    words = np.empty((len(runs), 4), dtype=np.uint64)
    _seed_words(seed, np.asarray(runs, dtype=np.uint64), words)
    raw = np.empty((len(runs), count), dtype=np.uint64)
    for row, run_words in zip(raw, words, strict=True):
        row[:] = np.random.PCG64(_SeedWords(run_words)).random_raw(count)
    return -1.0 + 2.0 * ((raw >> np.uint64(11)) * 2.0**-53)


@functools.cache
def _batch_draws_are_numpys() -> bool:
    """Whether :func:`_batch_unit_draws` gives this NumPy's own numbers (checked once a process,
    on a few runs): if a NumPy ever changed its seeding or its uniform law, the studies would
    keep the documented stream, through NumPy itself, at NumPy's speed."""
    probe = [0, 1, 4097, 2**32 - 1]
    expected = np.array([run_generator(7, run).uniform(-1.0, 1.0, size=5) for run in probe])
    return np.array_equal(_batch_unit_draws(7, probe, 5), expected)


def unit_draws(seed: int, runs: Sequence[int], count: int) -> np.ndarray:
    """``run_generator(seed, k).uniform(-1, 1, count)`` for each run ``k`` of ``runs``, shape
    (len(runs), count), the same numbers to the last bit. Built one run at a time, NumPy's
    ``SeedSequence`` and ``PCG64`` took 12 of the 22 µs a run of the calling thread's Python in
    a kinematic study (whose runs take about 120 µs on two cores); a batch's seed words are
    computed at once instead, and NumPy's ``PCG64`` is seeded from them."""
    small = 0 <= seed < 2**32 and all(0 <= run < 2**32 for run in runs)
    if small and len(runs) > 0 and _batch_draws_are_numpys():
        return _batch_unit_draws(seed, runs, count)
    draws = np.empty((len(runs), count))
    for row, run in zip(draws, runs, strict=True):
        row[:] = run_generator(seed, run).uniform(-1.0, 1.0, size=count)
    return draws


def initial_poses(scenario: Scenario, spec: MonteCarlo, runs: Sequence[int]) -> np.ndarray:
    """Initial ``(x, y, θ)`` of every robot in each of ``runs``, shape (len(runs), N, 3):
    uniform around the scenario's poses, run ``k``'s from ``run_generator(seed, k)``."""
    nominal = np.array([(r.initial.x, r.initial.y, r.initial.theta) for r in scenario.robots])
    spread = np.array([spec.position_spread, spec.position_spread, spec.heading_spread])
    draws = unit_draws(spec.seed, runs, nominal.size).reshape(len(runs), *nominal.shape)
    return nominal + draws * spread


def initial_conditions(scenario: Scenario, spec: MonteCarlo, run: int) -> np.ndarray:
    """Initial ``(x, y, θ)`` of every robot in run ``run``: uniform around the scenario's poses."""
    return initial_poses(scenario, spec, (run,))[0]


def run_scenario(scenario: Scenario, spec: MonteCarlo, run: int) -> Scenario:
    """The scenario of run ``run`` alone (same everything, the run's initial poses)."""
    poses = initial_conditions(scenario, spec, run)
    robots = tuple(
        dataclasses.replace(
            robot,
            initial=InitialState(
                x=float(x), y=float(y), theta=float(theta), v=robot.initial.v, omega=robot.initial.omega
            ),
        )
        for robot, (x, y, theta) in zip(scenario.robots, poses, strict=True)
    )
    suffix = f"-run{run}"
    return dataclasses.replace(scenario, name=scenario.name[: NAME_MAX - len(suffix)] + suffix, robots=robots)
