"""Atomic operations on numpy array elements inside numba kernels (LLVM atomics, seq_cst).

numba has no atomics of its own; these intrinsics emit LLVM ``cmpxchg``, ``atomicrmw`` and
atomic loads/stores on the address of ``arr[idx...]``. Use them on int64/uint64 arrays.

- ``atomic_cas(arr, idx, expected, new) -> old``: store ``new`` if the element equals
  ``expected``; always returns the previous value (success iff ``old == expected``);
- ``atomic_or(arr, idx, bits) -> old`` and ``atomic_add(arr, idx, n) -> old``;
- ``atomic_load(arr, idx)`` / ``atomic_store(arr, idx, value)``: loads and stores the
  compiler may not cache or reorder (for flags and published values).

``idx`` is a tuple of integers, one per dimension, e.g. ``atomic_or(masks, (slot, w), bit)``.
"""
from __future__ import annotations

import llvmlite.ir as ir
from numba.core import cgutils, types
from numba.extending import intrinsic

_ORDER = "seq_cst"


def _pointer(context, builder, aryty, ary, idxty, idx):
    array = context.make_array(aryty)(context, builder, ary)
    indices = cgutils.unpack_tuple(builder, idx, len(idxty))
    indices = [context.cast(builder, i, t, types.intp) for i, t in zip(indices, idxty)]
    return cgutils.get_item_pointer(context, builder, aryty, array, indices)


def _check(arr, idx):
    if not isinstance(arr, types.Array) or not isinstance(idx, types.BaseTuple) or len(idx) != arr.ndim:
        raise TypeError("atomics take (array, tuple of indices, ...)")


@intrinsic
def atomic_cas(typingctx, arr, idx, expected, new):
    _check(arr, idx)
    sig = arr.dtype(arr, idx, expected, new)

    def codegen(context, builder, signature, args):
        ptr = _pointer(context, builder, signature.args[0], args[0], signature.args[1], args[1])
        dt = signature.args[0].dtype
        cmp = context.cast(builder, args[2], signature.args[2], dt)
        val = context.cast(builder, args[3], signature.args[3], dt)
        res = builder.cmpxchg(ptr, cmp, val, _ORDER, _ORDER)
        return builder.extract_value(res, 0)

    return sig, codegen


def _rmw(op):
    def impl(typingctx, arr, idx, value):
        _check(arr, idx)
        sig = arr.dtype(arr, idx, value)

        def codegen(context, builder, signature, args):
            ptr = _pointer(context, builder, signature.args[0], args[0], signature.args[1], args[1])
            val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
            return builder.atomic_rmw(op, ptr, val, _ORDER)

        return sig, codegen

    return intrinsic(impl)


atomic_or = _rmw("or")
atomic_add = _rmw("add")


@intrinsic
def atomic_load(typingctx, arr, idx):
    _check(arr, idx)
    sig = arr.dtype(arr, idx)

    def codegen(context, builder, signature, args):
        ptr = _pointer(context, builder, signature.args[0], args[0], signature.args[1], args[1])
        return builder.load_atomic(ptr, _ORDER, 8)

    return sig, codegen


@intrinsic
def atomic_store(typingctx, arr, idx, value):
    _check(arr, idx)
    sig = types.void(arr, idx, value)

    def codegen(context, builder, signature, args):
        ptr = _pointer(context, builder, signature.args[0], args[0], signature.args[1], args[1])
        val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        builder.store_atomic(val, ptr, _ORDER, 8)
        return context.get_dummy_value()

    return sig, codegen


__all__ = ["atomic_cas", "atomic_or", "atomic_add", "atomic_load", "atomic_store"]
_ = ir  # llvmlite is what the builder methods above come from
