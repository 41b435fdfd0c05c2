"""Scratch memory that outlives a build: a :class:`Workspace` hands out the large arrays a build
needs (the reference rows, the node pool) and keeps them for the next build of a mesh of similar
size, as Embree keeps its memory in pools that it reuses.

A fresh array costs a page fault on the first touch of every 4 KiB page (Python's ``np.empty`` of
a large array often gets transparent huge pages, one made inside a compiled kernel gets none), and
an animation that rebuilds every frame pays that every frame. :class:`bonsai_bvh.Builder` holds a
workspace across its builds; ``bonsai_bvh.build`` uses a throw-away one. Arrays are allocated from
Python, 64-byte aligned, and grown by a quarter beyond what is asked when they must grow, so that
meshes whose size varies a little reuse them. Nothing a finished BVH holds may live in a workspace:
``api.build`` copies what would.

Measured (Crytek Sponza, 8 rebuilds of a jittered mesh in one process, 2 threads): in a loop,
glibc's allocator already hands the freed arrays of one build to the next, so ``bonsai_bvh.build``
page-faulted about 100 times per binned build and 0 to 25 for the other builders, against 0 with a
``Builder``, and the build times were the same within noise. The workspace pays where the allocator
does not recycle (the first builds of a process, other allocators, interleaved work of other
sizes); the faults are reported per build either way (``stats()["builder"]["page_faults"]``).
Interleaving builds with the making of their traceable structure was such a case (Breakfast Room:
about 4,800 faults per bonsais build, 3 us each on this project's VM): the buffers now come from
the pool of ``layouts/memory.py``, to which a throw-away workspace gives them back when it dies.
"""

from __future__ import annotations

import numpy as np

from ..layouts.memory import aligned_empty

GROWTH = 1.25
"""A buffer that must grow is made this much larger than asked."""


class Workspace:
    """Named, reusable scratch arrays.

    ``take(name, shape, dtype)`` returns an uninitialised C-contiguous array of that shape, a view
    of the buffer kept under ``name`` when it is large enough, else of a new one (which then stays).
    ``reused`` and ``allocated`` count the bytes handed out from kept and from new buffers.
    """

    def __init__(self):
        self._buffers: dict[str, np.ndarray] = {}
        self.reused = 0
        self.allocated = 0

    def take(self, name: str, shape, dtype=np.float32) -> np.ndarray:
        dtype = np.dtype(dtype)
        shape = tuple(int(s) for s in (shape if isinstance(shape, tuple) else (shape,)))
        n = int(np.prod(shape)) * dtype.itemsize
        buf = self._buffers.get(name)
        if buf is None or buf.nbytes < n:
            buf = aligned_empty((max(int(n * GROWTH), 64),), np.uint8)
            self._buffers[name] = buf
            self.allocated += n
        else:
            self.reused += n
        return buf[:n].view(dtype).reshape(shape)

    @property
    def nbytes(self) -> int:
        """Bytes the workspace holds."""
        return int(sum(b.nbytes for b in self._buffers.values()))

    def owns(self, a: np.ndarray) -> bool:
        """Whether ``a`` is (a view of) one of the workspace's buffers."""
        return any(np.shares_memory(a, b) for b in self._buffers.values())

    def clear(self) -> None:
        """Give the memory back."""
        self._buffers.clear()
