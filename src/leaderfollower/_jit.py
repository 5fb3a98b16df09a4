"""The decorator of the package's compiled functions: Numba's ``njit``, one machine code per signature.

Every compiled function of the package is ``numba.njit(cache=True, nogil=True, error_model="numpy")``:
cached on disk, releasing the GIL (the ensemble's threads and a sweep's workers run them side by
side) and with NumPy's rules for floating-point errors (a division by zero gives inf, as in the
arrays the vector field writes, instead of raising).

One thing is changed. Numba types a constant argument of a call from compiled code (``f(x, 0)``)
as a literal and compiles the callee once for each literal value it is called with: the lanes'
vector field was compiled seven times, the scalar engine's stage loop three times, each copy
seconds to minutes of LLVM's time on a fresh machine. A function made here is typed with its
arguments' plain types (``int64``, not ``Literal[int](0)``) when compiled code calls it, so it is
compiled once per signature. The ensemble's lanes keep Numba's typing (``specialise=True``): their
loops' bounds are constants there, which LLVM turns into a vector body without a remainder loop.
A literal argument does not prune the callee's branches either way (Numba prunes on literal
values only where they are constants of the function's own code): code that must hold one
controller's equations alone (``core.layout.KINEMATIC``, ...) gets them from a function inlined at
its call site (``inline=True``), with the controller a constant there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import njit, types


def jit(
    function: Callable | None = None, *, inline: bool = False, specialise: bool = False, error_model: str = "numpy"
) -> Any:
    """``@jit``, ``@jit(inline=True)``: the function compiled by Numba as this module says;
    ``specialise=True`` keeps Numba's typing, one machine code per constant it is called with."""

    def decorate(python_function: Callable) -> Any:
        dispatcher = njit(cache=True, nogil=True, error_model=error_model, inline="always" if inline else "never")(
            python_function
        )
        if not inline and not specialise:
            _type_plainly(dispatcher)
        return dispatcher

    return decorate if function is None else decorate(function)


def _type_plainly(dispatcher: Any) -> None:
    """Type the calls compiled code makes to ``dispatcher`` with the arguments' non-literal types."""
    literal_template = dispatcher.get_call_template

    def get_call_template(args: tuple, kws: dict) -> tuple:
        plain_args = tuple(types.unliteral(argument) for argument in args)
        plain_kws = {name: types.unliteral(argument) for name, argument in kws.items()}
        return literal_template(plain_args, plain_kws)

    dispatcher.get_call_template = get_call_template
