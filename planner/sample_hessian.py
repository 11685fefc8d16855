r"""Exact Lagrangian Hessian of the spline NLPs, assembled sample by sample (Ipopt ``hess_lag``).

Shared by the global-time-scale NLP (:mod:`planner.nlp`, one segment) and the per-segment
NLP (:mod:`planner.segnlp`, one time scale per waypoint segment). Variables are
``x = (vec P, s)`` with ``P`` the stacked control points of every segment (column-major)
and ``s`` the segments' time scales; sample ``j`` of segment ``i`` reads the jet
:math:`z_j = A_j x = (\mathrm{vec}\,Y_j, s_i / T_{0,i})` of ``d + 1`` control points of its
own segment, so the Hessian is :math:`\sigma \nabla^2 J + \nabla^2(\lambda_b^T g_b)
+ \sum_j A_j^T H_j A_j` with :math:`H_j = \nabla^2_z(\lambda_j^T g_j)` (22 x 22, one mapped
SX Function over the flatness map, paper Section III), formed on its structural support
only (:func:`planner.sample_functions.hessian_support`: 13 x 13 for the plain limits, whose
rows read the load's derivatives 2-5 and the time scale). The sum is formed in numpy on the
``(3(d+1)+1)^2`` local blocks and scattered into a fixed (block-banded) sparsity: one pass per
iteration, cost linear in the number of samples. Each :math:`H_j` clipped to its PSD part
throughout converges linearly (measured, earlier and again in the sixth session of
2026-12-25); the free-passage solves start clipped and turn exact (:data:`CONVEX_START`).

With ``yaw=True`` (the joint yaw of :mod:`planner.nlp`, one segment) the variables are
``x = (vec P, y, s)`` with ``y`` the yaw spline's control points, the sample jet is
:math:`z_j = (\mathrm{vec}\,Y_j, s/T_0, \psi_{\tau,j})` (25 entries: the yaw and its two
tau-derivatives :math:`B^{(k)}(\tau_j) y`) and the local blocks are ``(4(d+1)+1)^2``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynamics.flatness import N_PARAMS, N_XL_DERIVS

#: The per-sample jet z of every flat NLP: vec of the 3 x N_XD load jet (d^k x_L / dtau^k,
#: k = 0..6, column-major), then the time scale c, then (joint yaw) psi_tau, d psi/dtau,
#: d^2 psi/dtau^2. One layout for planner.nlp, planner.segnlp and this module.
N_XD = N_XL_DERIVS
N_YD = 3                       # derivatives 0..2 of psi (the flatness map reads psi, psi', psi'')
IZ_C = 3 * N_XD                # index of the time scale c in z (21)
NZ_LOAD = IZ_C + 1             # z without the yaw (22)
NZ_YAW = NZ_LOAD + N_YD        # z with the yaw jet (25)
MAP_MODE = "thread"

#: The Hessian of a solve with free passage times (free stage, its restarts, polish, re-centred
#: and refined re-solves) starts convexified: every per-sample block :math:`H_j` projected
#: onto its positive semi-definite part (eigenvalues clipped at 0), until the time scale has
#: changed by less than ``CONVEX_START[1]`` (relative) over the last ``CONVEX_START[0]``
#: evaluations (one per iteration), exact from then on to the end of the solve. The exact
#: Hessian alone is indefinite far from the optimum: Ipopt regularised ~90 % of the free
#: stage's iterations (``lg(rg)`` 1e-5..1e5, two factorisations each) and crept to a worse
#: local optimum (zig-zag 32: 169 iterations, a 19.0146 s plan); convexified the steps need no
#: regularisation, and the exact tail keeps Ipopt's fast local convergence (the convexified
#: Hessian alone converges linearly: 250 iterations not converged). Measured
#: (docs/mintime.md, sixth session of 2026-12-25): zig-zag 32 18.2045 s in 28-36 s CPU (main
#: 19.1035 s in 52 s); random missions mostly the same plans, some shorter, a few longer.
#: ``None``: exact throughout.
CONVEX_START = (5, 1e-3)

__all__ = ["CONVEX_START", "SampleHessian", "RowSparse", "psd_part", "segment_bases"]


def psd_part(H):
    r"""The positive semi-definite part of each symmetric matrix of the stack ``H`` (..., m, m):
    :math:`V \max(\Lambda, 0) V^T` of its eigen-decomposition, the nearest PSD matrix in the
    Frobenius norm (its lower triangle is read)."""
    w, V = np.linalg.eigh(H)
    return (V * np.maximum(w, 0.0)[..., None, :]) @ np.swapaxes(V, -1, -2)


def segment_bases(blocks):
    """Global sparse basis (rows (sample j, derivative k), columns = stacked control points).

    ``blocks``: per-segment basis stacks ``(7, N_i, n_i)``. Returns ``(Bs, seg_of)`` with
    ``Bs`` a CSR matrix ``(7 sum N_i, sum n_i)`` and ``seg_of`` the segment of every sample.
    """
    import scipy.sparse  # here, not at the top: only planner.segnlp needs it (~0.15 s)

    mats = [scipy.sparse.csr_matrix(np.transpose(B, (1, 0, 2)).reshape(-1, B.shape[2]))
            for B in blocks]
    Bs = scipy.sparse.block_diag(mats, format="csr")
    Bs.eliminate_zeros()
    seg_of = np.concatenate([np.full(B.shape[1], i) for i, B in enumerate(blocks)])
    return Bs, seg_of


class RowSparse:
    """The matrix of :func:`segment_bases` for products ``A @ X`` in numpy (no scipy import).

    Row ``i`` keeps its non-zeros in increasing column order (``cols``, ``vals``: ``(w, R)``,
    entry ``k`` of every row in one contiguous line, padded) and ``A @ X`` sums them in that
    order from 0.0, as scipy's CSR product does (``csr_matvec`` / ``csr_matvecs``): the same
    bits (``tests/test_startup.py``). A padded term is -0.0, the exact identity of ``+``.
    Keeps ``scipy.sparse`` (~0.15 s of CPU at import) out of every exact-Hessian plan; a
    product costs 1.5-2.5x scipy's (measured: 0.05 vs 0.02 ms at 16 control points, 0.24 vs
    0.16 ms at 200), a small part of a Hessian evaluation.
    """

    def __init__(self, blocks):
        cols, vals, counts, off = [], [], [], 0
        for B in blocks:
            M = np.transpose(B, (1, 0, 2)).reshape(-1, B.shape[2])   # rows (sample, deriv)
            r, c = np.nonzero(M)                                    # by row, columns ascending
            counts.append(np.bincount(r, minlength=M.shape[0]))
            cols.append(c + off)
            vals.append(M[r, c])
            off += M.shape[1]
        counts = np.concatenate(counts)
        self.shape = (counts.size, off)
        w = int(counts.max()) if counts.size else 0
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        row = np.repeat(np.arange(counts.size), counts)
        pos = np.arange(row.size) - start[row]                      # place within the row
        self.cols = np.zeros((w, counts.size), dtype=np.int64)
        self.vals = np.zeros((w, counts.size))
        pad = np.ones((w, counts.size), dtype=bool)
        self.cols[pos, row] = np.concatenate(cols)
        self.vals[pos, row] = np.concatenate(vals)
        pad[pos, row] = False
        self.pad = np.flatnonzero(pad)

    def __matmul__(self, X):
        """``A @ X`` for ``X`` of shape (n,) or (n, m)."""
        X = np.asarray(X, dtype=float)
        XT = X.T if X.ndim == 2 else X[None]
        out = np.empty((XT.shape[0], self.shape[0]))
        for j in range(XT.shape[0]):                                # one column of X at a time
            terms = np.take(XT[j], self.cols)                       # (w, R)
            terms *= self.vals
            terms.reshape(-1)[self.pad] = -0.0
            y = out[j]
            y[:] = 0.0
            for k in range(terms.shape[0]):                         # in the row's order
                y += terms[k]
        return out.T if X.ndim == 2 else out[0]


def _local_maps(blocks, degree, yaw=False):
    """Per-sample local maps ``A`` (N, nz, nc w+1) and global variable indices (N, nc w+1):
    ``nc = 3`` coordinates and ``nz = 22`` (jet, time scale), or with ``yaw`` ``nc = 4``
    (the yaw control points after the load's) and ``nz = 25`` (the yaw jet last)."""
    w = degree + 1
    nc, n_z = (4, NZ_YAW) if yaw else (3, NZ_LOAD)
    n_tot = sum(B.shape[2] for B in blocks)
    A_all, g_all = [], []
    off = 0
    for i, Bst in enumerate(blocks):
        n, N = Bst.shape[2], Bst.shape[1]
        nz = np.any(Bst != 0.0, axis=0)                                 # (N, n)
        i0 = np.array([np.nonzero(r)[0][0] for r in nz])
        i0 = np.minimum(i0, n - w)
        for j in range(N):
            assert not np.any(nz[j, :i0[j]]) and not np.any(nz[j, i0[j] + w:])
        A = np.zeros((N, n_z, nc * w + 1))
        for k in range(N_XD):
            rows = np.take_along_axis(Bst[k], i0[:, None] + np.arange(w)[None, :], axis=1)
            for a in range(3):
                A[:, a + 3 * k, a * w:(a + 1) * w] = rows
            if yaw and k < N_YD:
                A[:, NZ_LOAD + k, 3 * w:4 * w] = rows
        gidx = np.concatenate([(off + i0[:, None] + np.arange(w)[None, :] + n_tot * a)
                               for a in range(nc)] + [np.full((N, 1), nc * n_tot + i)],
                              axis=1)
        A_all.append(A)
        g_all.append(gidx)
        off += n
    return np.concatenate(A_all), np.concatenate(g_all), n_tot


class SampleHessian(ca.Callback):
    """Ipopt ``hess_lag`` callback (see the module docstring).

    Parameters: ``blocks`` per-segment basis stacks, ``point_hessian`` the per-sample
    Hessian Function and its support in ``z``
    (:class:`planner.sample_functions.PointHessian`), ``p_layout`` with slices ``veh``,
    ``T0`` (one per segment), ``psi`` and ``lp``; ``colloc`` the slice of the collocation
    multipliers in ``lam_g``; ``hess_rest`` the triu Hessian of the objective and the
    non-sample rows (same inputs as Ipopt's); ``yaw``: the yaw control points are variables
    (``point_hessian`` then differentiates the yaw jet too, 25 x 25); ``n_extra``: variables
    after the time scales that only ``hess_rest`` involves (the free passage times of
    :mod:`planner.passage`); ``convex_start``: each solve (:meth:`restart`) starts with the
    per-sample blocks convexified (:data:`CONVEX_START`).
    """

    def __init__(self, blocks, degree, point_hessian, p_layout, n_p, n_g, colloc, n_con,
                 n_lp, hess_rest, yaw=False, n_extra=0, convex_start=False):
        ca.Callback.__init__(self)
        self.convex_start = bool(convex_start) and CONVEX_START is not None
        self.restart()
        self.Bs_sparse = RowSparse(blocks)           # segment_bases' matrix, its product bits
        self.seg_of = np.concatenate([np.full(B.shape[1], i) for i, B in enumerate(blocks)])
        self.yaw = bool(yaw)
        self.nc, self.nz = (4, NZ_YAW) if self.yaw else (3, NZ_LOAD)
        if self.yaw:
            self.Bys_sparse = RowSparse([B[:3] for B in blocks])
        self.A, gidx, n_tot = _local_maps(blocks, degree, self.yaw)
        self.n_tot, self.S = n_tot, len(blocks)
        self.N = self.A.shape[0]
        self.n_con, self.n_lp = n_con, n_lp
        self.n_x = self.nc * n_tot + self.S + int(n_extra)     # + free passage times
        self.n_p, self.n_g = n_p, n_g
        self.p_layout, self.colloc = p_layout, colloc
        iu = np.triu_indices(self.A.shape[2])
        self.iu = iu
        rows_s, cols_s = gidx[:, iu[0]].ravel(), gidx[:, iu[1]].ravel()   # local order is
        # monotone in the global index, so the local upper triangle is the global one
        self.hess_rest = hess_rest
        sp_rest = hess_rest.sparsity_out(0)
        r_rest, c_rest = (np.array(v, dtype=np.int64) for v in sp_rest.get_triplet())
        nx = self.n_x
        keys = np.unique(np.concatenate([cols_s * nx + rows_s, c_rest * nx + r_rest]))
        cols_u, rows_u = keys // nx, keys % nx
        colind = np.searchsorted(cols_u, np.arange(nx + 1))
        self.sp = ca.Sparsity(nx, nx, colind.tolist(), rows_u.tolist())
        self.pos_s = np.searchsorted(keys, cols_s * nx + rows_s)
        self.pos_rest = np.searchsorted(keys, c_rest * nx + r_rest)
        self.nnz = keys.size
        # the products on the Hessian's support only (its other rows/columns are zero)
        self.act = np.asarray(point_hessian.support, dtype=np.int64)
        self.A_act = np.ascontiguousarray(self.A[:, self.act, :])
        self.ic = int(np.flatnonzero(self.act == IZ_C)[0]) if IZ_C in self.act else None
        self.hmap = point_hessian.function.map(self.N, MAP_MODE, 2)
        self.construct("slung_sample_hessian", {})

    def restart(self, convex=None):
        """A new solve begins: convexified again if ``convex_start`` (:data:`CONVEX_START`;
        ``convex`` overrides it for this solve)."""
        self.convex = self.convex_start if convex is None else bool(convex)
        self._scales = []
        self.convex_evals = 0

    def _convex_now(self, x):
        """Whether this evaluation convexifies; tracks the time scales ``x`` holds."""
        if not self.convex or CONVEX_START is None:
            return False
        k, rel = CONVEX_START
        s = np.array(x[self.nc * self.n_tot:self.nc * self.n_tot + self.S])
        self._scales.append(s)
        if len(self._scales) > k:
            old = self._scales.pop(0)
            if np.all(np.abs(s - old) < rel * np.abs(s)):
                self.convex = False
                return False
        self.convex_evals += 1
        return True

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i):
        return "triu_hess_gamma_x_x"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.n_x, self.n_p, 1, self.n_g)[i], 1)

    def get_sparsity_out(self, i):
        return self.sp

    def has_eval_buffer(self):
        return True

    def _buffers(self):
        """Zero-copy evaluation buffers of the mapped sample Hessian and the rest."""
        N = self.N
        self._in = [np.zeros(3 * N_XD * N), np.zeros(3 * N), np.zeros(N),
                    np.zeros(N_PARAMS * N), np.zeros(self.n_lp * N),
                    np.zeros(self.n_con * N)]
        self._H = np.zeros(self.act.size ** 2 * N)
        buf, self._hev = self.hmap.buffer()
        for i, v in enumerate(self._in):
            buf.set_arg(i, memoryview(v))
        buf.set_res(0, memoryview(self._H))
        self._hbuf = buf
        self._rest_out = np.zeros(self.hess_rest.nnz_out(0))
        self._rest_in = [np.zeros(self.n_x), np.zeros(self.n_p), np.zeros(1),
                         np.zeros(self.n_g)]
        rbuf, self._rev = self.hess_rest.buffer()
        for i, v in enumerate(self._rest_in):
            rbuf.set_arg(i, memoryview(v))
        rbuf.set_res(0, memoryview(self._rest_out))
        self._rbuf = rbuf
        self._p_last = None

    def eval_buffer(self, arg, res):
        if not hasattr(self, "_hev"):
            self._buffers()
        x = np.frombuffer(arg[0], dtype=float)
        p = np.frombuffer(arg[1], dtype=float)
        lam_f = np.frombuffer(arg[2], dtype=float)
        lam_g = np.frombuffer(arg[3], dtype=float)
        n, N, lay = self.n_tot, self.N, self.p_layout
        P = x[:3 * n].reshape(n, 3, order="F")
        T0 = np.asarray(p[lay["T0"]], dtype=float)[self.seg_of]
        s = x[self.nc * n:][self.seg_of]
        Y, psi, cc, veh, lpv, lam = self._in
        Y[:] = (self.Bs_sparse @ P).ravel()      # column-major 3 x 7N jets: (j, k) columns
        if self.yaw:
            psi[:] = self.Bys_sparse @ x[3 * n:4 * n]           # 1 x 3N yaw jets, (j, k)
        if self._p_last is None or not np.array_equal(self._p_last, p):
            if not self.yaw:
                psi[:] = p[lay["psi"]]
            veh[:] = np.tile(p[lay["veh"]], N)
            lpv[:] = np.tile(p[lay["lp"]], N)
            self._p_last = p.copy()
        cc[:] = s / T0
        lam[:] = lam_g[self.colloc]
        self._hev()
        na = self.act.size
        H = self._H.reshape(N, na, na)                  # H_j on its support (symmetric)
        if self._convex_now(x):
            H = psd_part(H)
        A = self.A_act                                  # its time-scale column set in place
        if self.ic is not None:
            A[:, self.ic, -1] = 1.0 / T0
        Hl = np.transpose(A, (0, 2, 1)) @ H @ A
        vals = np.bincount(self.pos_s, weights=Hl[:, self.iu[0], self.iu[1]].ravel(),
                           minlength=self.nnz)
        for dst, src in zip(self._rest_in, (x, p, lam_f, lam_g), strict=True):
            dst[:] = src
        self._rev()
        vals += np.bincount(self.pos_rest, weights=self._rest_out, minlength=self.nnz)
        np.frombuffer(res[0], dtype=float)[:] = vals
        return 0
