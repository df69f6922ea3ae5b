"""Shell energy E_e(x; p) = Σ_t W_t and its derivatives, assembled into fixed sparse patterns.

Chain rule through the fundamental-form entries (docs/design.md §5):

    ∂W/∂x = J_αᵀ g_α + Σ_e J_IIᵀ g_II
    K_t   = J_αᵀ H_α J_α + J_IIᵀ H_II J_II + Σ g_α ∇²α + Σ g_II ∇²II        (18 x 18)
    B_t   = J_αᵀ ∂g_α/∂p + J_IIᵀ ∂g_II/∂p                                   (18 x 15)

Unknowns live in a reduced DoF space (:class:`Dofs`): fixed coordinates are eliminated, and a few
gauge vertices may use a rotated frame so that pinning one or two of their coordinates removes
exactly the rigid modes the anchors leave free (docs/design.md §6).
"""

import copy

import numpy as np
import scipy.sparse as sp

from .forms import SecondForm, first_form, first_form_hessian, mat_to_sym, stencil_slots
from .material import StVK
from .plasticity import N_LOCAL, PlasticForms, RestGeometry


class Dofs:
    """Reduced coordinates y: ``x_v = F_v y_v`` (F_v orthonormal, identity but for gauge vertices),
    with the coordinates in ``fixed`` (boolean (n, 3), in the y frame) eliminated."""

    def __init__(self, n, fixed, frames=None):
        self.n = n
        self.frames = frames or {}
        self.fixed = np.asarray(fixed, bool).reshape(n, 3)
        free = ~self.fixed.ravel()
        self.index = np.full(3 * n, -1)
        self.index[free] = np.arange(free.sum())
        self.n_free = int(free.sum())
        self.free = np.flatnonzero(free)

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

    def add(self, x, dy_free, step=1.0):
        """x + step * (free update in y), returned in x coordinates."""
        y = self.to_y(x).ravel()
        y[self.free] += step * dy_free
        return self.to_x(y.reshape(-1, 3))

    def x_to_free_rows(self, vertices):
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
    """CSR pattern + scatter map for summing per-element blocks (np.bincount, no COO→CSR each time)."""

    def __init__(self, rows, cols, shape):
        valid = (rows >= 0) & (cols >= 0)
        self.valid = valid
        key = rows[valid] * shape[1] + cols[valid]
        uniq, self.scatter = np.unique(key, return_inverse=True)
        self.indices = (uniq % shape[1]).astype(np.int64)
        r = uniq // shape[1]
        self.indptr = np.searchsorted(r, np.arange(shape[0] + 1)).astype(np.int64)
        self.shape, self.nnz = shape, len(uniq)

    def assemble(self, blocks):
        data = np.bincount(self.scatter, weights=blocks[self.valid], minlength=self.nnz)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape)


def _psd_project(K):
    """Clamp negative eigenvalues of each symmetric block (m, d, d)."""
    w, V = np.linalg.eigh(K)
    return (V * np.maximum(w, 0)[:, None, :]) @ np.swapaxes(V, 1, 2)


class Shell:
    """The elastic shell on a fixed topology with rest shape X, thickness h and Poisson ratio ν."""

    def __init__(self, X, topology, dofs, thickness, poisson):
        self.faces = topology.faces
        self.opposite = topology.opposite
        self.neighbors = topology.neighbors
        self.dofs = dofs
        self.rest = RestGeometry(X, self.faces, self.neighbors)
        self.poisson = poisson
        self.thickness, self.material = thickness, StVK(thickness, poisson)
        m = len(self.faces)
        stencil = np.concatenate([self.faces, self.opposite], axis=1)       # (m, 6), -1 missing
        coord = np.where(stencil[:, :, None] >= 0, 3 * stencil[:, :, None] + np.arange(3), -1)
        coord = coord.reshape(m, 18)
        self.local_dof = np.where(coord >= 0, dofs.index[np.maximum(coord, 0)], -1)
        self.stencil = stencil
        # Elements touching a gauge vertex get their local blocks rotated into the y frame.
        self._gauge_elems = {}
        for v, F in dofs.frames.items():
            for t, slot in zip(*np.nonzero(stencil == v)):
                self._gauge_elems.setdefault(int(t), []).append((int(slot), F))
        r = np.repeat(self.local_dof, 18, axis=1)
        c = np.tile(self.local_dof, (1, 18))
        self.K_pattern = _Pattern(r.ravel(), c.ravel(), (dofs.n_free, dofs.n_free))
        nb = np.where(self.neighbors >= 0, self.neighbors, -1)
        pcols = np.concatenate([6 * np.arange(m)[:, None] + np.arange(6)] +
                               [np.where(nb[:, e:e + 1] >= 0, 6 * nb[:, e:e + 1] + 3 + np.arange(3), -1)
                                for e in range(3)], axis=1)                # (m, 15)
        self.p_cols = pcols
        rb = np.repeat(self.local_dof, N_LOCAL, axis=1)
        cb = np.tile(pcols, (1, 18))
        self.B_pattern = _Pattern(rb.ravel(), cb.ravel(), (dofs.n_free, 6 * m))
        self._II_slots = [stencil_slots(e) for e in range(3)]

    def with_thickness(self, thickness):
        """This shell with thickness h (a new object sharing the rest shape, DoFs and patterns)."""
        if thickness == self.thickness:
            return self
        out = copy.copy(self)
        out.thickness, out.material = thickness, StVK(thickness, self.poisson)
        return out

    # -- per-element pieces ------------------------------------------------------------------

    def _rotate_local(self, arr, axes):
        """Express local blocks touching gauge vertices in the y frame (x = F y)."""
        for t, slots in self._gauge_elems.items():
            for slot, F in slots:
                sl = slice(3 * slot, 3 * slot + 3)
                if 0 in axes:
                    arr[t, sl] = F.T @ arr[t, sl]
                if 1 in axes:
                    arr[t, :, sl] = arr[t, :, sl] @ F
        return arr

    def _II_jacobian(self, second):
        J = np.zeros((len(self.faces), 3, 18))
        for e in range(3):
            J[:, e, self._II_slots[e]] = second.grad[:, e]
        return J

    def forms(self, p, derivatives=False):
        return PlasticForms(self.rest, p, derivatives)

    def energy(self, x, plastic):
        alpha, _ = first_form(x, self.faces)
        second = SecondForm(x, self.faces, self.opposite)
        return self.material.evaluate(alpha, second.II, plastic.abar, plastic.bbar, order=0).W.sum()

    def derivatives(self, x, plastic, hessian=True, project=False, mixed=False):
        """Energy, reduced gradient, reduced K (optionally PSD-projected per element), and B
        (``mixed``; ``out["mixed"]()`` computes it afterwards from the same pieces)."""
        alpha, Ja = first_form(x, self.faces)
        second = SecondForm(x, self.faces, self.opposite)
        mat = self.material.evaluate(alpha, second.II, plastic.abar, plastic.bbar, order=2 if hessian else 1)
        m = len(self.faces)
        JII = self._II_jacobian(second)
        g = np.zeros((m, 18))
        g[:, :9] = (mat.g_alpha[:, None, :] @ Ja)[:, 0]
        g += (mat.g_II[:, None, :] @ JII)[:, 0]
        out = {"energy": mat.W.sum()}
        g = self._rotate_local(g[:, :, None], (0,))[:, :, 0]
        out["gradient"] = np.bincount(self.local_dof[self.local_dof >= 0], weights=g[self.local_dof >= 0],
                                      minlength=self.dofs.n_free)
        if hessian:
            K = np.zeros((m, 18, 18))
            K[:, :9, :9] = np.swapaxes(Ja, 1, 2) @ (mat.H_alpha @ Ja) + first_form_hessian(mat.g_alpha)
            K += np.swapaxes(JII, 1, 2) @ (mat.H_II @ JII) + second.hessian(mat.g_II)
            if project:
                K = _psd_project(K)
            K = self._rotate_local(K, (0, 1))
            out["K"] = self.K_pattern.assemble(K.reshape(m, -1).ravel())

        def mixed_derivative():
            dga_da, dgb_da, dgb_db = mat.mixed()
            da = mat_to_sym(plastic.dabar)                     # (m, 15, 3)
            db = mat_to_sym(plastic.dbbar)
            dga = dga_da @ np.swapaxes(da, 1, 2)               # (m, 3, 15)
            dgb = dgb_da @ np.swapaxes(da, 1, 2) + dgb_db @ np.swapaxes(db, 1, 2)
            Bl = np.zeros((m, 18, N_LOCAL))
            Bl[:, :9] = np.swapaxes(Ja, 1, 2) @ dga
            Bl += np.swapaxes(JII, 1, 2) @ dgb
            Bl = self._rotate_local(Bl, (0,))
            return self.B_pattern.assemble(Bl.reshape(m, -1).ravel())

        if mixed:
            out["B"] = mixed_derivative()
        out["mixed"] = mixed_derivative   # B at this x later, from this evaluation's pieces
        return out
