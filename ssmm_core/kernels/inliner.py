"""numba's IR inliner without its quadratic copy: a compile-time fix, the compiled code unchanged.

``inline="always"`` makes numba's ``InlineInlinables`` pass splice a callee's IR into each
caller (``numba.core.inline_closurecall.InlineWorker.inline_ir``). That method copies the callee's
IR twice (a copy to mutate, a copy of that to return), each time one block at a time with
``copy.deepcopy``, and each block's copy takes a private copy of the scope with every variable
of the callee (numba issue 8989): the cost grows as blocks x variables, and the kernels'
callees are large (the ABA's body: ~100 blocks by ~5000 variables once its own helpers are
inlined). :func:`install` gives each ``inline_ir`` call a ``copy`` whose ``deepcopy`` of a block
shares one memo with the other blocks of the same scope, so a copy of the IR copies its scope
once. The copy is the same IR (its blocks share one scope, as the callee's do), and numba emits
the same LLVM IR and machine code, byte for byte (``tests/test_inliner.py``); the plant's first
compile takes ~15-20 % less CPU (docs/benchmarks.md, "numba's inliner").

``SSMM_NUMBA_INLINER=numba`` in the environment leaves numba's own copy in place.
"""
from __future__ import annotations

import copy
import os

import numba
from numba.core import inline_closurecall, ir

#: the numba minor versions whose ``InlineWorker.inline_ir`` this was checked against (it copies
#: with the module-level ``copy.deepcopy``, block by block, in its local ``copy_ir``)
CHECKED = ("0.68",)

_numba_inline_ir = inline_closurecall.InlineWorker.inline_ir


class _SharedScopeCopies:
    """The ``copy`` module as one ``inline_ir`` call sees it: the blocks of one scope are
    deep-copied with one memo, so their scope and its variables are copied once."""

    def __init__(self):
        self._memos = {}

    def deepcopy(self, x, memo=None):
        if memo is None and isinstance(x, ir.Block):
            # keyed by the scope's id, the scope kept alive with its memo: no id is reused
            memo = self._memos.setdefault(id(x.scope), ({}, x.scope))[0]
        return copy.deepcopy(x, memo)


def _inline_ir(self, *args, **kwargs):
    inline_closurecall.copy = _SharedScopeCopies()  # numba compiles under its global lock
    try:
        return _numba_inline_ir(self, *args, **kwargs)
    finally:
        inline_closurecall.copy = copy


_inline_ir.shared_scope_copies = True


def _matches() -> bool:
    """Whether this numba's ``inline_ir`` is the one the fix was checked against."""
    if not numba.__version__.startswith(tuple(v + "." for v in CHECKED)):
        return False
    if getattr(inline_closurecall, "copy", None) is not copy:
        return False
    nested = [c for c in _numba_inline_ir.__code__.co_consts if getattr(c, "co_name", "") == "copy_ir"]
    return len(nested) == 1 and "deepcopy" in nested[0].co_names


def installed() -> bool:
    """Whether numba's inliner copies with shared scopes in this process."""
    return getattr(inline_closurecall.InlineWorker.inline_ir, "shared_scope_copies", False)


def install() -> bool:
    """Install the shared-scope copy into numba's inliner (once per process, whichever copy of
    this package asks first) unless ``SSMM_NUMBA_INLINER=numba`` or this numba is not one of
    :data:`CHECKED`; returns :func:`installed`."""
    if not installed() and os.environ.get("SSMM_NUMBA_INLINER", "") != "numba" and _matches():
        inline_closurecall.InlineWorker.inline_ir = _inline_ir
    return installed()
