"""The C side of the compiled steps (``native_step``, ``drivetrain``): their C signatures and
typed pointers at the addresses a ``ctx`` array holds. numba only: the drivetrain FMU imports
it without the dynamics kernels."""
from numba import types
from numba.extending import intrinsic

#: the C signature of every step: int32 step(int64 *ctx, float64 t, float64 h)
STEP_SIGNATURE = types.int32(types.CPointer(types.int64), types.float64, types.float64)
#: the C signature of an output update: int32 refresh(int64 *ctx)
REFRESH_SIGNATURE = types.int32(types.CPointer(types.int64))


def _pointer_at(dtype):
    """An intrinsic: the ``dtype`` pointer at an integer address (a numpy array's ``ctypes.data``)."""
    ptr = types.CPointer(dtype)

    @intrinsic
    def pointer(typingctx, address):
        if not isinstance(address, types.Integer):
            return None

        def codegen(context, builder, sig, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr))
        return ptr(address), codegen
    return pointer


f64_pointer, i64_pointer, i32_pointer = (_pointer_at(t) for t in (types.float64, types.int64, types.int32))
