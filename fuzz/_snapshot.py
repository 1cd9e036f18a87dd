"""Deep copies of a whole in-process vehicle (fuzz_autopilot.py starts every input from a
copy of the same snapshot, so that each input is replayable on its own).

``copy.deepcopy`` shares functions, so a closure such as the autopilot's command handlers
(``lambda t, p: self.core.land(t)``) would still act on the snapshot; here a closure is
rebuilt around copies of its cells. struct.Struct objects (the codecs' precompiled
layouts) are rebuilt from their format.
"""

from __future__ import annotations

import contextlib
import copy
import copyreg
import struct
import types

copyreg.pickle(struct.Struct, lambda s: (struct.Struct, (s.format,)))


def _copy_function(f, memo):
    if f.__closure__ is None:
        return f
    cells = tuple(types.CellType() for _ in f.__closure__)
    g = types.FunctionType(f.__code__, f.__globals__, f.__name__, f.__defaults__, cells)
    g.__kwdefaults__ = f.__kwdefaults__
    g.__qualname__ = f.__qualname__
    memo[id(f)] = g
    for src, dst in zip(f.__closure__, cells):
        try:
            value = src.cell_contents
        except ValueError:          # an empty cell
            continue
        dst.cell_contents = copy.deepcopy(value, memo)
    return g


@contextlib.contextmanager
def _closures_copied():
    saved = copy._deepcopy_dispatch.get(types.FunctionType)
    copy._deepcopy_dispatch[types.FunctionType] = _copy_function
    try:
        yield
    finally:
        if saved is None:
            del copy._deepcopy_dispatch[types.FunctionType]
        else:
            copy._deepcopy_dispatch[types.FunctionType] = saved


def clone(obj):
    """A deep copy of `obj` that shares no mutable state with it, closures included."""
    with _closures_copied():
        return copy.deepcopy(obj)
