"""Values whose arrays carry no reference count (numba only).

Every read of an array held in a named tuple or a struct costs numba an atomic reference-count
update; inside a kernel's inner loops (the walks, the lazy field) those updates cost more than
the work. :func:`unmanaged` returns the same value with every array's ``meminfo`` set to NULL:
reading it then updates nothing. The caller must keep the owners of the arrays alive while the
unmanaged value is in use, and must never return one of its arrays to Python.
"""

from __future__ import annotations

from typing import Any

from numba.core import cgutils, types
from numba.extending import intrinsic


def _strip(context: Any, builder: Any, ty: Any, value: Any) -> Any:
    if isinstance(ty, types.Array):
        ary = context.make_array(ty)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        out = value
        for n, t in enumerate(getattr(ty, "types", ())):
            item = builder.extract_value(value, n)
            out = builder.insert_value(out, _strip(context, builder, t, item), n)
        return out
    return value


@intrinsic
def unmanaged(typingctx, val):  # type: ignore[no-untyped-def]
    """The same value with every array's reference count detached (NULL meminfo)."""

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return _strip(context, builder, sig.args[0], args[0])

    return val(val), codegen
