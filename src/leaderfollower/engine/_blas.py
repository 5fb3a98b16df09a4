"""The BLAS products of DOP853, called from compiled code the way ``np.dot`` calls them, minus the wrapper.

SciPy's DOP853 forms every combination of stages with ``np.dot``; the compiled port must make the
same BLAS calls to agree with it to the last bit. Numba's ``np.dot`` makes them too, but around each
call it builds array views and checks shapes that may raise, and in a loop run 10^5 times per
simulation their atomic reference counting cost as much as the products. These intrinsics pass the
arrays' data pointers straight to the BLAS entry points Numba's ``np.dot`` itself uses
(``numba_xxgemv``, ``numba_xxdot``: SciPy's BLAS), with the same arguments, so the results are
those of ``np.dot``. Only C-contiguous float64 arrays type-check; their sizes are not checked:
``weights`` must have at least ``count`` entries and ``out`` as many as ``rows`` has columns.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.linalg import ensure_blas

ensure_blas()  # SciPy's BLAS, which Numba's np.dot calls

_CHAR = ir.IntType(8)
_INT = ir.IntType(32)
_POINTER = cgutils.voidptr_t


def _contiguous(array_type, ndim: int) -> bool:
    return (
        isinstance(array_type, types.Array)
        and array_type.ndim == ndim
        and array_type.dtype == types.float64
        and array_type.layout == "C"
    )


def _data(context, builder, array_type, value):
    return builder.bitcast(context.make_array(array_type)(context, builder, value).data, _POINTER)


def _slot(context, builder, value: float):
    return builder.bitcast(cgutils.alloca_once_value(builder, context.get_constant(types.float64, value)), _POINTER)


@intrinsic
def combine_rows(typingctx, rows, count, weights, out):
    """``out[:] = np.dot(rows[:count].T, weights[:count])`` for ``rows`` of shape (k, n), as one
    ``dgemv('n')`` on the Fortran-ordered (n, count) transpose, exactly as ``np.dot`` calls it."""
    if not (_contiguous(rows, 2) and _contiguous(weights, 1) and _contiguous(out, 1)):
        return None  # no typing: only C-contiguous float64 arrays have the layout passed to BLAS
    signature = types.void(rows, count, weights, out)

    def codegen(context, builder, sig, args):
        rows_value, count_value, weights_value, out_value = args
        intp = context.get_value_type(types.intp)
        size = cgutils.unpack_tuple(builder, context.make_array(sig.args[0])(context, builder, rows_value).shape)[1]
        columns = context.cast(builder, count_value, sig.args[1], types.intp)
        function = cgutils.get_or_insert_function(
            builder.module,
            ir.FunctionType(_INT, [_CHAR, _CHAR, intp, intp, _POINTER, _POINTER, intp, _POINTER, _POINTER, _POINTER]),
            "numba_xxgemv",
        )
        builder.call(function, (
            ir.Constant(_CHAR, ord("d")), ir.Constant(_CHAR, ord("n")), size, columns,
            _slot(context, builder, 1.0), _data(context, builder, sig.args[0], rows_value), size,
            _data(context, builder, sig.args[2], weights_value), _slot(context, builder, 0.0),
            _data(context, builder, sig.args[3], out_value),
        ))  # fmt: skip
        return context.get_dummy_value()

    return signature, codegen


@intrinsic
def dot_self(typingctx, vector):
    """``np.dot(x, x)`` of a contiguous float64 vector, by the same ``ddot`` call as ``np.dot``."""
    if not _contiguous(vector, 1):
        return None
    signature = types.float64(vector)

    def codegen(context, builder, sig, args):
        (value,) = args
        intp = context.get_value_type(types.intp)
        (size,) = cgutils.unpack_tuple(builder, context.make_array(sig.args[0])(context, builder, value).shape)
        function = cgutils.get_or_insert_function(
            builder.module,
            ir.FunctionType(_INT, [_CHAR, _CHAR, intp, _POINTER, _POINTER, _POINTER]),
            "numba_xxdot",
        )
        result = cgutils.alloca_once_value(builder, context.get_constant(types.float64, 0.0))
        data = _data(context, builder, sig.args[0], value)
        builder.call(function, (ir.Constant(_CHAR, ord("d")), ir.Constant(_CHAR, 0), size, data, data,
                                builder.bitcast(result, _POINTER)))  # fmt: skip
        return builder.load(result)

    return signature, codegen
