"""What one solve leaves for the next on the same mesh (live mode, baking, a re-solve).

The pieces that depend only on the rest mesh, anchors and settings -- topology, the shell's DoFs
and sparsity patterns, the plastic Laplacian and the regularizer factors -- are kept under a key
made of exactly the inputs each is built from. Targets and warm starts may differ between solves
that share them; any other change rebuilds the piece. One value per piece is kept (the latest).
"""

import hashlib
from collections import Counter

import numpy as np


def fingerprint(*parts):
    """A digest of arrays (dtype, shape and bytes) and plain values (their repr)."""
    h = hashlib.blake2b(digest_size=16)
    for part in parts:
        if isinstance(part, np.ndarray):
            part = np.ascontiguousarray(part)
            h.update(repr((part.dtype.str, part.shape)).encode())
            h.update(part.tobytes())
        else:
            h.update(repr(part).encode())
        h.update(b"|")
    return h.hexdigest()


class Reuse:
    """A memo of solver pieces: ``get(name, key, build)`` returns the kept value of ``name`` if
    it was built under ``key``, else builds and keeps it. ``hits``/``builds`` count per name."""

    def __init__(self):
        self._items = {}
        self.hits, self.builds = Counter(), Counter()

    def get(self, name, key, build):
        held = self._items.get(name)
        if held is not None and held[0] == key:
            self.hits[name] += 1
            return held[1]
        self._items.pop(name, None)  # free the old piece before building its replacement
        value = build()
        self._items[name] = (key, value)
        self.builds[name] += 1
        return value
