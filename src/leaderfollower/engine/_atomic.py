"""Atomic operations on elements of int64 arrays, for compiled code that threads share.

Numba has no atomics on the CPU. The ensemble engine's threads take runs from one queue and
publish the runs they finished, and the Python thread that feeds them publishes the initial states
it has written: LLVM's atomic load, store and compare-exchange, with acquire and release ordering,
make every write before a release visible to a thread that sees it with an acquire, on any
processor (x86's ordinary loads and stores already are; AArch64's are not).
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from leaderfollower._jit import jit


def _is_int64_array(array) -> bool:
    return isinstance(array, types.Array) and array.dtype == types.int64 and array.ndim == 1


def _element(context, builder, signature, args):
    """The pointer to ``array[index]`` (no wraparound: indices are never negative here)."""
    array_type, index_type = signature.args[0], signature.args[1]
    array = context.make_array(array_type)(context, builder, args[0])
    index = context.cast(builder, args[1], index_type, types.intp)
    return cgutils.get_item_pointer(context, builder, array_type, array, [index], wraparound=False)


@intrinsic
def load_acquire(typingctx, array, index):
    """``array[index]``, read after every write the thread that stored it with release made."""
    if not (_is_int64_array(array) and isinstance(index, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        return builder.load_atomic(_element(context, builder, signature, args), "acquire", 8)

    return types.int64(array, index), codegen


@intrinsic
def store_release(typingctx, array, index, value):
    """``array[index] = value``, visible only after every write this thread made before it."""
    if not (_is_int64_array(array) and isinstance(index, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        stored = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store_atomic(stored, _element(context, builder, signature, args), "release", 8)
        return context.get_dummy_value()

    return types.none(array, index, value), codegen


@intrinsic
def compare_exchange(typingctx, array, index, expected, desired):
    """Set ``array[index]`` to ``desired`` if it holds ``expected``, as one step that no other
    thread can split; whether it did."""
    integers = all(isinstance(arg, types.Integer) for arg in (index, expected, desired))
    if not (_is_int64_array(array) and integers):
        return None

    def codegen(context, builder, signature, args):
        old = context.cast(builder, args[2], signature.args[2], types.int64)
        new = context.cast(builder, args[3], signature.args[3], types.int64)
        pointer = _element(context, builder, signature, args)
        swapped = builder.cmpxchg(pointer, old, new, "acq_rel", "acquire")
        return builder.extract_value(swapped, 1)

    return types.boolean(array, index, expected, desired), codegen


@jit(error_model="python")
def publish(array, index: int, value: int) -> None:
    """``array[index] = value`` with release ordering, for Python code: what it wrote into other
    arrays before is visible to a compiled thread that reads this element with acquire."""
    store_release(array, index, value)
