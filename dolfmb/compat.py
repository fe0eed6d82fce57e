"""Work-arounds for defects of the interpreter that dolfmb runs on.

CPython 3.13.0 and 3.13.1 cache the bound method of a :class:`functools.singledispatchmethod` per
instance in a ``WeakKeyDictionary`` whose values are closures over the instance itself, so no
instance is ever freed (python/cpython#127750, fixed in 3.13.2 by dropping the cache). UFL's
``DAGTraverser`` dispatches through such methods (``apply_derivatives``, ``apply_coefficient_split``),
and each traverser keeps its memo of the expressions it visited, which hold the forms' Functions and
through them the mesh. A run's forms thus kept its mesh and the mesh's MPI communicators alive for
the life of the process: about 13 communicators per :func:`dolfmb.simulate.simulate`, and MPICH
aborts the process when its 2048 context ids are used up (a test worker after ~150 runs).

:func:`drop_singledispatch_caches` switches the cache off, in the way the interpreter itself does
when an instance cannot be a weak key (``_method_cache = None``: every lookup then dispatches
afresh, as on 3.12 and 3.13.2). On an interpreter without the cache it does nothing.
"""

import functools
import gc
import weakref


def _has_leaking_cache() -> bool:
    """This interpreter's singledispatchmethod keeps a per-instance WeakKeyDictionary cache."""
    probe = functools.singledispatchmethod(lambda self, arg: None)
    return isinstance(getattr(probe, "_method_cache", None), weakref.WeakKeyDictionary)


def drop_singledispatch_caches() -> None:
    """Switch off the per-instance cache of every :class:`functools.singledispatchmethod`, those made
    so far (found by the garbage collector) and those made from now on (python/cpython#127750)."""
    if not _has_leaking_cache():
        return
    cls = functools.singledispatchmethod
    if not getattr(cls.__init__, "_dolfmb_no_cache", False):
        original = cls.__init__

        @functools.wraps(original)
        def __init__(self, func):
            original(self, func)
            self._method_cache = None

        __init__._dolfmb_no_cache = True
        cls.__init__ = __init__
    for obj in gc.get_objects():
        if type(obj) is cls:
            obj._method_cache = None
