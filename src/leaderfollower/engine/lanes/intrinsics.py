"""LLVM intrinsics Numba does not expose, for the lanes: a fused multiply-add, the processor's
cycle counter, and views of arrays that nobody counts references to."""

from __future__ import annotations

import platform

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from leaderfollower._jit import jit


@intrinsic
def fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``, which vectorises to ``vfmadd``): the
    fused multiply-add of OpenBLAS's kernels, which Numba does not expose (no ``math.fma``)."""
    if not all(isinstance(arg, types.Float) for arg in (a, b, c)):
        return None
    signature = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, sig, args):
        double = ir.DoubleType()
        function = builder.module.declare_intrinsic("llvm.fma", [double], ir.FunctionType(double, [double] * 3))
        return builder.call(function, args)

    return signature, codegen


HAS_TIME_STAMPS = platform.machine().lower() in ("x86_64", "amd64")
"""Whether :func:`cycle_counter` reads a counter: x86-64's ``rdtsc`` works in user mode; the
cycle counters of other processors (AArch64's ``pmccntr_el0``) may trap there."""


@intrinsic
def cycle_counter(typingctx):
    """The processor's time-stamp counter (LLVM's ``llvm.readcyclecounter``; 0 where not
    HAS_TIME_STAMPS): when each run retires, so that a benchmark can tell how much of a study's
    wall time its last runs take. Timing only: no result depends on it."""

    def codegen(context, builder, sig, args):
        counter = ir.IntType(64)
        if not HAS_TIME_STAMPS:
            return ir.Constant(counter, 0)
        function = builder.module.declare_intrinsic("llvm.readcyclecounter", (), ir.FunctionType(counter, []))
        return builder.call(function, [])

    return types.int64(), codegen


@jit(specialise=True, error_model="python")
def time_stamp() -> int:
    """The time-stamp counter now, in the units of :attr:`leaderfollower.engine.ensemble.EnsembleRuns.retired_at`."""
    return cycle_counter()


def _without_meminfo(context, builder, value_type, value):
    """``value`` with every array in it (itself, or the members of a tuple) pointing at the same
    data through a null memory-info pointer: an array nobody counts references to."""
    if isinstance(value_type, types.Array):
        array = context.make_array(value_type)(context, builder, value=value)
        array.meminfo = cgutils.get_null_value(array.meminfo.type)
        array.parent = cgutils.get_null_value(array.parent.type)
        return array._getvalue()
    if isinstance(value_type, types.BaseTuple):
        for index, member_type in enumerate(value_type):
            member = builder.extract_value(value, index)
            value = builder.insert_value(value, _without_meminfo(context, builder, member_type, member), index)
    return value


@intrinsic
def borrowed(typingctx, value):
    """``value`` (an array, or a tuple holding arrays) as borrowed views of the same memory.

    Numba counts references with an atomic increment and decrement of each array argument of a
    function that calls another non-inlined one; its pruning pass leaves those, so every stage
    paid some 40 pairs (27 in lanes_rhs alone), on counters the threads share (measured: 29 % of
    the kinematic loop's time). A view without memory info makes them a null test. The caller
    must keep the owners alive while the views are in use (see
    :func:`leaderfollower.engine.lanes.stepper.integrate_runs`), and no view may escape.
    """

    def codegen(context, builder, signature, args):
        return _without_meminfo(context, builder, signature.args[0], args[0])

    return value(value), codegen
