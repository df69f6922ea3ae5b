"""Shell energy E_e(x; p) = Σ_t W_t and its derivatives, assembled into fixed sparse patterns.

Chain rule through the fundamental-form entries (docs/design.md §5):

    ∂W/∂x = J_αᵀ g_α + Σ_e J_IIᵀ g_II
    K_t   = J_αᵀ H_α J_α + J_IIᵀ H_II J_II + Σ g_α ∇²α + Σ g_II ∇²II        (18 x 18)
    B_t   = J_αᵀ ∂g_α/∂p + J_IIᵀ ∂g_II/∂p                                   (18 x 15)

Unknowns live in a reduced DoF space (:class:`Dofs`): fixed coordinates are eliminated, a few
gauge vertices may use a rotated frame so that pinning one or two of their coordinates removes
exactly the rigid modes the anchors leave free, and surface anchors eliminate one vertex each
by an affine change of variables (:class:`Tie`; docs/design.md §6).
"""

import copy
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from .forms import SecondForm, first_form, first_form_hessian, mat_to_sym, mid_edge_scalars, stencil_slots
from .material import StVK
from .plasticity import N_LOCAL, PlasticForms, RestGeometry


class Tie:
    """Surface anchors held exactly: ``A x = A X`` (r independent rows of barycentric weights,
    the same for each axis), solved for one *pivot* vertex per row, ``x_P = A_P⁻¹ (A X − A_R x_R)``
    (``P`` the pivots, ``R`` the other columns). The pivots are picked by column-pivoted QR among
    ``candidates`` (fully free vertices without a gauge frame), so ``A_P`` is well conditioned;
    rows that depend on others (two anchors at one point) are dropped.

    ``rows`` (r, n) csr, ``pivots`` (r,), ``inv`` = A_P⁻¹ (r, r), ``rest`` = A X (r, 3),
    ``M`` = −A_P⁻¹ A_R (r, n) csr, zero on the pivot columns: ``dx_P = M dx``.
    """

    def __init__(self, A, X, candidates):
        A = sp.csr_matrix(A)
        cand = np.intersect1d(np.unique(A.indices), np.flatnonzero(candidates))
        Ac = A[:, cand].toarray()
        rows = cols = np.zeros(0, np.int64)
        if Ac.size:
            _, R, rows = scipy.linalg.qr(Ac.T, mode="economic", pivoting=True)
            d = np.abs(np.diag(R))
            rows = np.sort(rows[:int((d > 1e-9 * d.max()).sum())])
            _, _, cols = scipy.linalg.qr(Ac[rows], mode="economic", pivoting=True)
        self.rows, self.pivots = A[rows], cand[cols[:len(rows)]]
        self.inv = np.linalg.inv(self.rows[:, self.pivots].toarray())
        self.rest = self.rows @ X
        M = (-sp.csr_matrix(self.inv) @ self.rows).tolil()
        M[:, self.pivots] = 0.0
        self.M = M.tocsr()
        self.M.eliminate_zeros()

    def project(self, x):
        """x (n, 3) with the pivots moved so that ``A x = A X`` (a copy)."""
        x = x.copy()
        x[self.pivots] += self.inv @ (self.rest - self.rows @ x)
        return x


class Dofs:
    """Reduced coordinates y: ``x_v = F_v y_v`` (F_v orthonormal, identity but for gauge vertices),
    with the coordinates in ``fixed`` (boolean (n, 3), in the y frame) eliminated and, with a
    :class:`Tie`, the pivots' coordinates too: the free y (``n_free``, where the shell assembles
    unless ``P`` is a signed :meth:`selection`) are ``P z`` of the unknowns z, ``P``
    (n_free, n_free − 3 r) the identity on the others and the rows of ``Tie.M`` on the pivots.
    With a ``mirror`` ``(partner (n,), R (3, 3))`` instead, z holds the mirror-symmetric
    displacements only (:meth:`_mirror_map`). ``P`` is None when z is the free y."""

    def __init__(self, n, fixed, frames=None, tie=None, mirror=None):
        self.n = n
        self.frames = frames or {}
        self.fixed = np.asarray(fixed, bool).reshape(n, 3)
        free = ~self.fixed.ravel()
        self.index = np.full(3 * n, -1)
        self.index[free] = np.arange(free.sum())
        self.n_free = int(free.sum())
        self.free = np.flatnonzero(free)
        self.tie, self.P = tie, None
        if mirror is not None:
            if tie is not None:
                raise ValueError("a mirror reduction and surface anchors do not combine")
            self.P = self._mirror_map(*mirror)
        elif tie is not None and len(tie.pivots):
            pivot = self.index[3 * tie.pivots[:, None] + np.arange(3)].ravel()   # (i, axis) order
            keep = np.setdiff1d(np.arange(self.n_free), pivot)
            S = sp.csr_matrix((np.ones(len(keep)), (keep, np.arange(len(keep)))),
                              shape=(self.n_free, len(keep)))
            partners = np.unique(tie.M.indices)
            tied = (sp.kron(tie.M[:, partners], sp.eye(3)) @ self._x_rows(partners) @ S).tocoo()
            self.P = (S + sp.csr_matrix((tied.data, (pivot[tied.row], tied.col)),
                                        shape=S.shape)).tocsr()

    def _mirror_map(self, partner, R):
        """P (n_free, z) onto the displacements with ``dx_π(v) = R dx_v``: the unknowns are the
        free y of each pair's first vertex (v < π(v)) and of the plane's vertices (π(v) = v); in y
        coordinates ``dy_π(v) = T_v dy_v`` with ``T_v = F_π(v)ᵀ R F_v``. A plane vertex keeps the
        y coordinates its T leaves unchanged (T diagonal ±1 there: off the plane's normal). Raises
        ValueError where ``fixed`` or the frames are not mirror-closed."""
        n = self.n
        T = np.broadcast_to(R, (n, 3, 3)).copy()
        for v in set(self.frames) | set(partner[list(self.frames)].tolist()):
            T[v] = self.frames.get(int(partner[v]), np.eye(3)).T @ R @ self.frames.get(int(v), np.eye(3))
        plane = np.flatnonzero(partner == np.arange(n))
        diagonal = np.einsum("vii->vi", T[plane])
        if not np.allclose(T[plane], diagonal[:, :, None] * np.eye(3), atol=1e-12):
            raise ValueError("a gauge frame on the mirror plane does not fit the mirror")
        own = np.full(3 * n, -1)
        v, b = np.divmod(self.free, 3)
        first = (v < partner[v]) | ((v == partner[v]) & (T[v, b, b] > 0))
        own[self.free[first]] = np.arange(first.sum())
        rows, cols, vals = [self.index[self.free[first]]], [np.arange(first.sum())], [np.ones(first.sum())]
        image = np.flatnonzero(np.arange(n) > partner)
        for bi in range(3):
            for c in range(3):
                t = T[partner[image], bi, c]                    # dy_v = T_π(v) dy_π(v)
                on = np.abs(t) > 1e-12
                r, j = self.index[3 * image[on] + bi], own[3 * partner[image[on]] + c]
                if ((r >= 0) != (j >= 0)).any():
                    raise ValueError("the fixed coordinates are not mirror-closed")
                rows.append(r[r >= 0]), cols.append(j[r >= 0]), vals.append(t[on][r >= 0])
        rows, cols, vals = (np.concatenate(a) for a in (rows, cols, vals))
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_free, int(first.sum())))

    @property
    def n_unknowns(self):
        return self.n_free if self.P is None else self.P.shape[1]

    def selection(self):
        """``(unknown (n_free,), sign (n_free,))`` when each free y is ± one unknown or none
        (−1, 0) – a mirror reduction without general frames –, so an assembly can scatter into
        the unknowns directly; None otherwise."""
        if self.P is None or np.diff(self.P.indptr).max(initial=0) > 1:
            return None
        P = self.P.tocoo()
        unknown, sign = np.full(self.n_free, -1), np.zeros(self.n_free)
        unknown[P.row], sign[P.row] = P.col, P.data
        return unknown, sign

    def reduce(self, a, both=False):
        """``Pᵀ a`` (a gradient or the rows of B), ``Pᵀ a P`` with ``both`` (K)."""
        if self.P is None:
            return a
        return (self.P.T @ a @ self.P).tocsr() if both else self.P.T @ a

    def to_y(self, x):
        y = x.copy()
        for v, F in self.frames.items():
            y[v] = F.T @ x[v]
        return y

    def to_x(self, y):
        x = y.copy()
        for v, F in self.frames.items():
            x[v] = F @ y[v]
        return x

    def add(self, x, dz, step=1.0):
        """x + step * (update ``dz`` of the unknowns), in x coordinates; the tie is enforced
        again so round-off does not build up."""
        y = self.to_y(x).ravel()
        y[self.free] += step * (dz if self.P is None else self.P @ dz)
        return self.constrain(self.to_x(y.reshape(-1, 3)))

    def constrain(self, x):
        """x (n, 3) with the surface anchors at rest (:meth:`Tie.project`); x itself without."""
        return x if self.P is None or self.tie is None else self.tie.project(x)

    def x_to_free_rows(self, vertices):
        """Sparse (3k, number of unknowns) map from the unknowns to the x coordinates of
        ``vertices``."""
        rows = self._x_rows(vertices)
        return rows if self.P is None else (rows @ self.P).tocsr()

    def _x_rows(self, vertices):
        """Sparse (3k, n_free) map from free y-DoFs to the x coordinates of ``vertices``."""
        rows, cols, vals = [], [], []
        for r, v in enumerate(vertices):
            F = self.frames.get(int(v), np.eye(3))
            for a in range(3):
                for b in range(3):
                    j = self.index[3 * v + b]
                    if j >= 0 and F[a, b] != 0:
                        rows.append(3 * r + a), cols.append(j), vals.append(F[a, b])
        return sp.csr_matrix((vals, (rows, cols)), shape=(3 * len(vertices), self.n_free))


class _Pattern:
    """CSR pattern + scatter maps for summing per-element blocks (np.bincount, no COO→CSR each
    time): ``per`` entries per element, in element order, summed one of ``blocks`` (slices of
    the elements) at a time (:meth:`part`), so the elements can be evaluated block by block.

    Each block keeps the entries it touches (sorted) and each of its values' place among them:
    a block's sum costs its own size, not the pattern's. Faces in mesh order touch entries all
    over K (on both armadillos every block spans 99.9% of it, and touches 4-18% of it)."""

    def __init__(self, rows, cols, shape, per, blocks):
        valid = (rows >= 0) & (cols >= 0)
        key = rows[valid] * shape[1] + cols[valid]
        uniq, scatter = np.unique(key, return_inverse=True)
        index = np.int32 if len(uniq) < 2 ** 31 and max(shape) < 2 ** 31 else np.int64  # half the memory
        del key
        scatter = scatter.astype(index)
        starts = np.concatenate([[0], np.cumsum(valid.reshape(-1, per).sum(1))])
        touched, place = np.zeros(len(uniq), bool), np.empty(len(uniq), index)
        self._blocks = {}
        for block in blocks:
            entries = scatter[starts[block.start]:starts[block.stop]]
            touched[entries] = True
            distinct = np.flatnonzero(touched).astype(index)
            touched[distinct] = False
            place[distinct] = np.arange(len(distinct), dtype=index)
            self._blocks[block.start, block.stop] = distinct, place[entries]
        self.valid, self.per = valid, per
        self.indices = (uniq % shape[1]).astype(index)
        r = uniq // shape[1]
        self.indptr = np.searchsorted(r, np.arange(shape[0] + 1)).astype(index)
        self.shape, self.nnz = shape, len(uniq)

    def part(self, block, values):
        """The sum of the elements in slice ``block``, one of the pattern's blocks (values
        (b, per) or anything of that size), as ``(entries, data)``: the entries of the (nnz,)
        data the block touches and their sums."""
        entries, place = self._blocks[block.start, block.stop]
        mine = self.valid[block.start * self.per:block.stop * self.per]
        return entries, np.bincount(place, weights=np.ravel(values)[mine], minlength=len(entries))

    @staticmethod
    def add(data, part):
        """Add a :meth:`part` to the (nnz,) ``data``, in place."""
        entries, values = part
        data[entries] += values                       # entries are distinct: no lost updates

    def total(self, parts):
        """The (nnz,) data of the sum of ``parts`` (:meth:`part`'s), added as they come."""
        data = np.zeros(self.nnz)
        for part in parts:
            self.add(data, part)
        return data

    def matrix(self, data):
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)


#: Faces per block of the element loops: bounds the (block, 18, 18) temporaries, and the blocks
#: are evaluated in parallel threads (numpy releases the GIL in its array loops). A block's
#: temporaries are about 16 kB per face, two blocks at a time: 2048 faces keep them near 60 MB
#: (8192 peaked 56 MB higher on the 25k armadillo, in no less time).
BLOCK_FACES = 2048
#: Fewer faces than this are one block: handing work to a thread would cost more than it saves.
MIN_SPLIT = 4096
#: Blocks per worker: two keep both cores busy while one thread holds the GIL between numpy
#: calls; each block costs a pass over K's pattern, so more do not pay.
BLOCKS_PER_WORKER = 2

_pool, _pool_lock = None, threading.Lock()


def _workers():
    """Cores this process may run on, at most 4: each worker holds one block's temporaries, and
    more than 2 cores were not measured."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(cores or 1, 4))


def face_blocks(m, workers=None):
    """Slices of ``range(m)`` the element loops run on: :data:`BLOCKS_PER_WORKER` per worker,
    more for big meshes."""
    n = 1 if m < MIN_SPLIT else max(BLOCKS_PER_WORKER * (workers or _workers()), -(-m // BLOCK_FACES))
    edges = np.linspace(0, m, n + 1).astype(np.int64)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def _map(fn, items):
    """fn(item) for item in items, in order, computed in the process's shared thread pool when
    there are several. An iterator: a caller that reduces the results as they come holds a few
    blocks' results at a time, not all of them."""
    global _pool
    items = list(items)
    if len(items) == 1:
        return iter([fn(items[0])])
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(_workers(), thread_name_prefix="plastic-deform-shell")
    return _pool.map(fn, items)


def _psd_project(K):
    """Clamp negative eigenvalues of each symmetric block (m, d, d)."""
    w, V = np.linalg.eigh(K)
    return (V * np.maximum(w, 0)[:, None, :]) @ np.swapaxes(V, 1, 2)


class Shell:
    """The elastic shell on a fixed topology with rest shape X, thickness h and Poisson ratio ν.

    ``elements`` (e,) and ``weights`` (e,): the faces whose energies are summed, with their
    weights (default: every face, once). A mirror-symmetric solve sums each mirror pair once,
    twice over (:meth:`~.symmetry.Mirror.elements`): on symmetric x and p that is the energy, and
    its derivatives along the symmetric displacements (``dofs``) are exact; ``plastic_map``
    (6m, 6m), the projection onto the symmetric plastic states, makes B's exact too.
    ``blocks``: slices of the elements the element loops run on (default :func:`face_blocks`)."""

    def __init__(self, X, topology, dofs, thickness, poisson, elements=None, weights=None,
                 plastic_map=None, blocks=None):
        self.faces = topology.faces
        self.opposite = topology.opposite
        self.neighbors = topology.neighbors
        self.dofs = dofs
        self.rest = RestGeometry(X, self.faces, self.neighbors)
        self.poisson = poisson
        self.thickness, self.material = thickness, StVK(thickness, poisson)
        m = len(self.faces)
        self.elements = np.arange(m) if elements is None else np.asarray(elements, np.int64)
        self.weights = None if weights is None else np.asarray(weights, np.float64)
        self.plastic_map = plastic_map
        e = self.elements
        stencil = np.concatenate([self.faces[e], self.opposite[e]], axis=1)  # (e, 6), -1 missing
        coord = np.where(stencil[:, :, None] >= 0, 3 * stencil[:, :, None] + np.arange(3), -1)
        coord = coord.reshape(len(e), 18)
        self.local_dof = np.where(coord >= 0, dofs.index[np.maximum(coord, 0)], -1)
        # A signed selection of the free y (mirror) is folded into the scatter: no Pᵀ K P.
        selection, self.local_sign, n = dofs.selection(), None, dofs.n_free
        if selection is not None:
            unknown, sign = selection
            self.local_sign = np.where(self.local_dof >= 0, sign[self.local_dof], 0.0)
            self.local_dof = np.where(self.local_dof >= 0, unknown[self.local_dof], -1)
            n = dofs.n_unknowns
        self.n_rows = n
        self.stencil = stencil
        # Elements touching a gauge vertex get their local blocks rotated into the y frame.
        self._gauge_elems = {}
        for v, F in dofs.frames.items():
            for t, slot in zip(*np.nonzero(stencil == v)):
                self._gauge_elems.setdefault(int(t), []).append((int(slot), F))
        self.blocks = face_blocks(len(e)) if blocks is None else list(blocks)
        r = np.repeat(self.local_dof, 18, axis=1)
        c = np.tile(self.local_dof, (1, 18))
        self.K_pattern = _Pattern(r.ravel(), c.ravel(), (n, n), 18 * 18, self.blocks)
        nb = self.neighbors[e]
        pcols = np.concatenate([6 * e[:, None] + np.arange(6)] +
                               [np.where(nb[:, k:k + 1] >= 0, 6 * nb[:, k:k + 1] + 3 + np.arange(3), -1)
                                for k in range(3)], axis=1)                # (e, 15)
        self.p_cols = pcols
        rb = np.repeat(self.local_dof, N_LOCAL, axis=1)
        cb = np.tile(pcols, (1, 18))
        self.B_pattern = _Pattern(rb.ravel(), cb.ravel(), (n, 6 * m), 18 * N_LOCAL, self.blocks)
        self._II_slots = [stencil_slots(k) for k in range(3)]
        self._every_face = elements is None

    def _faces_of(self, block):
        """The faces of the elements in slice ``block`` (the slice itself while the elements
        are every face: views, not copies)."""
        return block if self._every_face else self.elements[block]

    def _weighted(self, arr, block):
        """Per-element values (b, ...) times the elements' weights."""
        if self.weights is None:
            return arr
        w = self.weights[block]
        return arr * w.reshape((-1,) + (1,) * (arr.ndim - 1))

    def _to_unknowns(self, a, both=False):
        """An assembled gradient, B (or K, ``both``) in the unknowns: ``Dofs.reduce``, unless the
        selection is folded into the scatter and it is there already."""
        return a if self.local_sign is not None else self.dofs.reduce(a, both)

    def _local(self, arr, axes, block):
        """Local blocks (b, 18, k) of the elements in slice ``block`` in the unknowns: rotated
        into the gauge frames, signed by the selection (``axes`` of the 18 DoFs: 0, 1) and
        weighted."""
        arr = self._rotate_local(arr, axes, block)
        if self.local_sign is not None:
            sign = self.local_sign[block]
            if 0 in axes:
                arr = arr * sign[:, :, None]
            if 1 in axes:
                arr = arr * sign[:, None, :]
        return self._weighted(arr, block)

    def with_thickness(self, thickness):
        """This shell with thickness h (a new object sharing the rest shape, DoFs and patterns)."""
        if thickness == self.thickness:
            return self
        out = copy.copy(self)
        out.thickness, out.material = thickness, StVK(thickness, self.poisson)
        return out

    # -- per-element pieces ------------------------------------------------------------------

    def _rotate_local(self, arr, axes, block):
        """Express local blocks (of the elements in slice ``block``) touching gauge vertices in
        the y frame (x = F y)."""
        for t, slots in self._gauge_elems.items():
            if not block.start <= t < block.stop:
                continue
            i = t - block.start
            for slot, F in slots:
                sl = slice(3 * slot, 3 * slot + 3)
                if 0 in axes:
                    arr[i, sl] = F.T @ arr[i, sl]
                if 1 in axes:
                    arr[i, :, sl] = arr[i, :, sl] @ F
        return arr

    def _II_jacobian(self, second):
        J = np.zeros((len(second.II), 3, 18))
        for e in range(3):
            J[:, e, self._II_slots[e]] = second.grad[:, e]
        return J

    def forms(self, p):
        return PlasticForms(self.rest, p)

    def energy(self, x, plastic):
        def block(b):
            f = self._faces_of(b)
            alpha, _ = first_form(x, self.faces[f])
            II = mid_edge_scalars(x, self.faces[f], self.opposite[f])
            W = self.material.evaluate(alpha, II, plastic.abar[f], plastic.bbar[f], order=0).W
            return self._weighted(W, b).sum()
        return sum(_map(block, self.blocks))

    def derivatives(self, x, plastic, hessian=True, project=False, mixed=False):
        """Energy, gradient, K (optionally PSD-projected per element) in the unknowns of
        :class:`Dofs`, and B (``mixed``; ``out["mixed"]()`` computes it afterwards from the same
        pieces). The faces are evaluated in :attr:`blocks`, in parallel."""

        def block(b):
            f = self._faces_of(b)
            alpha, Ja = first_form(x, self.faces[f])
            second = SecondForm(x, self.faces[f], self.opposite[f])
            mat = self.material.evaluate(alpha, second.II, plastic.abar[f], plastic.bbar[f],
                                         order=2 if hessian else 1)
            JII = self._II_jacobian(second)
            g = np.zeros((len(Ja), 18))
            g[:, :9] = (mat.g_alpha[:, None, :] @ Ja)[:, 0]
            g += (mat.g_II[:, None, :] @ JII)[:, 0]
            g = self._local(g[:, :, None], (0,), b)[:, :, 0]
            dof = self.local_dof[b]
            grad = np.bincount(dof[dof >= 0], weights=g[dof >= 0], minlength=self.n_rows)
            K = None
            if hessian:
                K = np.zeros((len(Ja), 18, 18))
                K[:, :9, :9] = np.swapaxes(Ja, 1, 2) @ (mat.H_alpha @ Ja) + first_form_hessian(mat.g_alpha)
                K += np.swapaxes(JII, 1, 2) @ (mat.H_II @ JII) + second.hessian(mat.g_II)
                if project:
                    K = _psd_project(K)
                K = self.K_pattern.part(b, self._local(K, (0, 1), b))
            return self._weighted(mat.W, b).sum(), grad, K, (b, f, Ja, JII, mat)

        # Summed as the blocks come: one K's data at a time, not one per block.
        energy, gradient, pieces = 0.0, 0.0, []
        K = np.zeros(self.K_pattern.nnz) if hessian else None
        for e, g, Kb, piece in _map(block, self.blocks):
            energy, gradient = energy + e, gradient + g
            if hessian:
                self.K_pattern.add(K, Kb)
            pieces.append(piece)
        out = {"energy": energy, "gradient": self._to_unknowns(gradient)}
        if hessian:
            out["K"] = self._to_unknowns(self.K_pattern.matrix(K), both=True)

        def mixed_block(pieces):
            b, f, Ja, JII, mat = pieces
            dga_da, dgb_da, dgb_db = mat.mixed()
            da = mat_to_sym(plastic.dabar[f])                  # (b, 15, 3)
            db = mat_to_sym(plastic.dbbar[f])
            dga = dga_da @ np.swapaxes(da, 1, 2)               # (b, 3, 15)
            dgb = dgb_da @ np.swapaxes(da, 1, 2) + dgb_db @ np.swapaxes(db, 1, 2)
            Bl = np.zeros((len(Ja), 18, N_LOCAL))
            Bl[:, :9] = np.swapaxes(Ja, 1, 2) @ dga
            Bl += np.swapaxes(JII, 1, 2) @ dgb
            return self.B_pattern.part(b, self._local(Bl, (0,), b))

        def mixed_derivative():
            data = self.B_pattern.total(_map(mixed_block, pieces))
            B = self._to_unknowns(self.B_pattern.matrix(data))
            return (B if self.plastic_map is None else B @ self.plastic_map).tocsr()

        if mixed:
            out["B"] = mixed_derivative()
        out["mixed"] = mixed_derivative   # B at this x later, from this evaluation's pieces
        return out
