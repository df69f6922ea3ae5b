"""What one solve leaves for the next (live mode, baking, a re-solve): one cache, one rule.

The rule: a piece is kept under its name and the fingerprint of exactly the inputs it is built
from, and is only ever handed back for the same inputs. A lookup with other inputs builds the
piece again; the cache never decides that "close enough" inputs may share a piece. Each name
keeps its latest ``keep`` pieces (one unless :attr:`Reuse.KEEP` says more), the oldest goes first.

Who keeps what, each keyed by its inputs:

- per series of solves (the :class:`Reuse` a caller passes to :func:`~.api.solve`): topology
  (triangles), the shell's DoFs and sparsity patterns (rest mesh, anchors, gauges, ν), the
  plastic Laplacian L with LᵀL (rest mesh), the regularizer factors (L, damping_l2, α, β,
  spread, locality, damping decade) and the final state of the last solve (:mod:`.warm_start`:
  shell, backend, h, p and the vertices the solve returned, so only a warm start from that very
  result finds it);
- per process (:data:`.factorization.PATTERNS`): what a sparse factorization needs from a
  matrix's sparsity pattern alone (orderings, CHOLMOD templates).

Targets may differ between solves that share pieces: no piece is built from them.
"""

import hashlib
import threading
from collections import Counter, OrderedDict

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
    """A memo of solver pieces under the rule of the module docstring.

    ``get(name, key, build)`` returns the kept piece of ``name`` built under ``key`` (a
    :func:`fingerprint`), else builds and keeps it; ``find``/``keep`` look up and store a piece
    that is produced rather than built (a solve's final state). ``hits``/``builds`` count per
    name. Thread-safe: two solves of one process may share the process-wide cache."""

    #: Pieces kept per name beyond the default one: four sparsity patterns (the stiffness matrix
    #: and the regularizer's two blocks, plus one spare). One regularizer factor only: keeping
    #: the factor of a second damping decade saved 4 of 22 factorizations on the 25k armadillo
    #: (2 s of 190) for 114 MB there, and its stretch block alone is 380 MB at 86k faces.
    KEEP = {"cholmod_pattern": 4}

    def __init__(self):
        self._items = {}
        self.hits, self.builds = Counter(), Counter()
        self._lock = threading.RLock()  # a build may look up another piece
        self._after = []

    def find(self, name, key):
        """The piece of ``name`` kept under ``key``, or None."""
        with self._lock:
            kept = self._items.get(name, {})
            if key in kept:
                self.hits[name] += 1
                return kept[key]
            return None

    def kept(self, name):
        """The pieces of ``name`` kept now (a list)."""
        with self._lock:
            return list(self._items.get(name, {}).values())

    def after(self, work):
        """Queue ``work()``, what the next solve would do first, for :meth:`finish`; a new
        solve drops what was not done (it does what it needs itself)."""
        self._after.append(work)

    def finish(self):
        """Do the queued work: the solver process calls this once a result is sent, so a live
        drag's next solve finds its pieces ready."""
        while self._after:
            self._after.pop(0)()

    def drop_pending(self):
        self._after.clear()

    def keep(self, name, key, value):
        """Keep ``value`` under ``key``, dropping the oldest pieces of ``name`` beyond its count."""
        with self._lock:
            kept = self._items.setdefault(name, OrderedDict())
            kept.pop(key, None)
            while len(kept) >= self.KEEP.get(name, 1):
                kept.popitem(last=False)
            kept[key] = value
            return value

    def get(self, name, key, build):
        with self._lock:
            value = self.find(name, key)
            if value is None:
                kept = self._items.get(name, {})
                while len(kept) >= self.KEEP.get(name, 1):  # free old pieces before building
                    kept.popitem(last=False)
                value = self.keep(name, key, build())
                self.builds[name] += 1
            return value
