"""The project's own C-OPT(k, N) solver: a primal active-set method on Riccati recursions.

C-OPT (eq. C-OPT) with a stage constraint ``lower <= F z_i + G u_i <= upper`` whose ``G`` is
square and invertible (both gates of :mod:`illusion.receivers`) is a box-constrained LQ
problem in the variables ``v_i = F z_i + G u_i``::

    u_i = G^{-1} (v_i - F z_i),
    z_{i+1} = Abar z_i + Bbar v_i,        Abar = A - B G^{-1} F,   Bbar = B G^{-1},
    u_i' R u_i = (v_i - F z_i)' Rbar (v_i - F z_i),                 Rbar = G^{-T} R G^{-1},
    lower <= v_i <= upper.

Three facts make it fast while staying exact:

* **Riccati, not dense algebra.** For a fixed working set (which ``v_i`` components sit on a
  bound) the equality-constrained problem is a time-varying LQ problem: one backward Riccati
  recursion and one forward pass, ``O(N)`` work (a dense condensed QP costs ``O(N^3)``). The
  gradient that gives the bound multipliers is one adjoint (costate) pass, also ``O(N)``.
* **Warm start.** Receding-horizon problems at consecutive stages share most of their active
  set: the previous solution shifted by one stage starts the next solve, usually one or two
  active-set changes from the optimum.
* **Separable axes.** With diagonal ``Q`` and ``R`` (the paper's) the two axes of the plane do
  not interact at all; the problem splits into independent blocks (found from the sparsity
  of the matrices, not assumed), each with a scalar input.

The kernels are compiled with numba. Every answer is certified in the original variables
(``_certify``: primal feasibility, stationarity, dual feasibility and complementarity,
with tolerances relative to the problem's data); an answer that fails is never returned:
the Riccati step (after a condensed one), then DAQP, are tried, each certified the same way,
and only when none passes is :class:`~illusion.errors.NumericalError` raised. The weights'
common scale is divided out first (the argmin does not depend on it).
"""

from __future__ import annotations

import copy

import numba
import numpy as np
import scipy.linalg

from illusion.errors import InputError, NumericalError
from illusion.notices import numba_cache_fallback
from illusion.producers.model import StageConstraint, check_horizon, weight_pair

# Before the kernels below are decorated: a cache folder numba cannot write falls back with
# one warning (illusion.notices), never an import that fails.
numba_cache_fallback(__file__)

#: Up to this many decision variables per block, the condensed (dense Cholesky) step is
#: faster than the Riccati recursion; beyond it the Riccati step's O(N) cost wins.
DENSE_MAX_VARIABLES = 40

#: Above this condition number of a block's condensed Hessian, ``"auto"`` takes the Riccati
#: step even for short horizons: with ``|1 - K_r| > 1`` the closed-loop matrix ``Abar`` of the
#: motion-aware gate has powers growing like ``|1 - K_r|^N`` and the condensed inverse loses
#: ``log10(cond)`` digits.
DENSE_COND_MAX = 1e6

#: Relative tolerance of the active-set method's multiplier signs (scaled by the gradient).
KKT_RTOL = 1e-9

#: Relative tolerance of the certificate (``_certify``): residuals are compared with
#: ``CERT_RTOL`` times the size of the terms they are computed from (the problem's data at
#: this solve: no absolute floor, so the weights' common scale does not matter).
CERT_RTOL = 1e-9
#: The same for the multipliers (stationarity, dual feasibility, complementarity): an exact
#: method's residual is ~1e-12 of the terms, a wrong plan's (the condensed inverse at
#: ``|1 - K_r| > 1``) ~10 and more.
CERT_DUAL_RTOL = 1e-8
#: Plus this many units of round-off times the growth ``max_k ||Abar^k||`` of the
#: closed-loop matrix over the horizon (``|1 - K_r|^N`` under the motion-aware gate: the
#: multipliers' backward pass runs through ``Abar'`` and is that sensitive).
CARRIED_ROUNDOFF = 1e3 * np.finfo(float).eps


@numba.njit(cache=True, inline="always")
def _cholesky(M, L, n):
    """Factor ``M[:n, :n] = L L'`` in place into ``L``; False if not positive definite."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = np.sqrt(s)
        inv = 1.0 / L[j, j]  # one division per column: divisions dominate tiny factorisations
        for i in range(j + 1, n):
            t = M[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * inv
    return True


@numba.njit(cache=True, inline="always")
def _cholesky_solve(L, x, n):
    """Overwrite ``x[:n]`` with ``(L L')^{-1} x[:n]``."""
    for i in range(n):
        t = x[i]
        for k in range(i):
            t -= L[i, k] * x[k]
        x[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= L[k, i] * x[k]
        x[i] = t / L[i, i]


@numba.njit(cache=True, inline="always")
def _eqp(Ab, Bb, Qs, Qt, S, Rb, n, m, z0, v, W, v_out, Z, ws):
    """Equality-constrained LQ step: minimise over free ``v`` with ``v[W != 0]`` fixed.

    The backward Riccati recursion gives each stage's feedback on the free components
    (:func:`_riccati_backward`), the forward pass the minimiser and its states
    (:func:`_forward_pass`). Writes the minimiser into ``v_out : (T, m)`` (fixed components
    copied from ``v``) and the states into ``Z : (T + 1, n)``. ``ws`` holds the workspaces
    (:func:`_carve`). Returns False if a reduced Hessian is not positive definite.
    """
    K, kk = ws[2], ws[3]
    if not _riccati_backward(Ab, Bb, Qs, Qt, S, Rb, n, m, v, W, ws):
        return False
    _forward_pass(Ab, Bb, n, m, z0, v, W, K, kk, v_out, Z)
    return True


@numba.njit(cache=True, inline="always")
def _riccati_backward(Ab, Bb, Qs, Qt, S, Rb, n, m, v, W, ws):
    """Backward Riccati recursion with affine terms, ``V_i(z) = z'P_i z / 2 + p_i'z`` from
    ``P_{N+1} = Q``, ``p_{N+1} = 0``: the feedback ``v_f = K_f z_i + k_f`` of each stage's free
    components into ``K[i] : (m, n)``, ``kk[i] : (m,)`` (zero rows for fixed ones).

    Per stage (the comments name the steps): the quadratic model in ``(z_i, v_i)``, its
    linear terms from ``p_{i+1}`` and the fixed components, the gains by one Cholesky
    factorisation of the free block ``Mff``, the value function one stage back. (One
    kernel, not one per step: each array handed to a kernel costs a reference count, and
    per stage that costs more than the stage's arithmetic.) Returns False if ``Mff`` is not
    positive definite. Explicit loops: the matrices are tiny (n <= 4, m <= 2).
    """
    K, kk, P, p = ws[2], ws[3], ws[4], ws[5]
    Mzz, Mzv, Mvv, Mff, Lff = ws[6], ws[7], ws[8], ws[9], ws[10]
    rhs, cz, cv, free = ws[11], ws[12], ws[13], ws[23]
    T = v.shape[0]
    for r in range(n):
        p[r] = 0.0
        for c in range(n):
            P[r, c] = Qt[r, c]
    for i in range(T - 1, -1, -1):
        # Mzz = Qs_i + Ab' P Ab, Mzv = S + Ab' P Bb, Mvv = Rb + Bb' P Bb (P symmetric).
        for r in range(n):
            for c in range(n):
                t = Qs[i, r, c]
                for a in range(n):
                    pa = 0.0
                    for b in range(n):
                        pa += P[a, b] * Ab[b, c]
                    t += Ab[a, r] * pa
                Mzz[r, c] = t
            for c in range(m):
                t = S[r, c]
                for a in range(n):
                    pb = 0.0
                    for b in range(n):
                        pb += P[a, b] * Bb[b, c]
                    t += Ab[a, r] * pb
                Mzv[r, c] = t
        for r in range(m):
            for c in range(m):
                t = Rb[r, c]
                for a in range(n):
                    pb = 0.0
                    for b in range(n):
                        pb += P[a, b] * Bb[b, c]
                    t += Bb[a, r] * pb
                Mvv[r, c] = t
        # Linear terms: cz = Ab'p + Mzv[:, c] v_c, cv = Bb'p + Mvv[:, c] v_c (fixed c).
        nf = 0
        for j in range(m):
            if W[i, j] == 0:
                free[nf] = j
                nf += 1
        for r in range(n):
            t = 0.0
            for a in range(n):
                t += Ab[a, r] * p[a]
            cz[r] = t
        for r in range(m):
            t = 0.0
            for a in range(n):
                t += Bb[a, r] * p[a]
            cv[r] = t
        for j in range(m):
            if W[i, j] != 0:
                vj = v[i, j]
                for r in range(n):
                    cz[r] += Mzv[r, j] * vj
                for r in range(m):
                    cv[r] += Mvv[r, j] * vj
        for j in range(m):
            kk[i, j] = 0.0
            for c in range(n):
                K[i, j, c] = 0.0
        if nf > 0:
            for a in range(nf):
                for b in range(nf):
                    Mff[a, b] = Mvv[free[a], free[b]]
            if not _cholesky(Mff, Lff, nf):
                return False
            # K_f = -Mff^{-1} Mfz and k_f = -Mff^{-1} cv_f, one right-hand side at a time.
            for r in range(n + 1):
                for a in range(nf):
                    rhs[a] = Mzv[r, free[a]] if r < n else cv[free[a]]
                _cholesky_solve(Lff, rhs, nf)
                for a in range(nf):
                    if r < n:
                        K[i, free[a], r] = -rhs[a]
                    else:
                        kk[i, free[a]] = -rhs[a]
        # P_i = Mzz + Mzf K_f, p_i = cz + Mzf k_f; symmetrised against round-off.
        for r in range(n):
            t = cz[r]
            for a in range(nf):
                t += Mzv[r, free[a]] * kk[i, free[a]]
            p[r] = t
            for c in range(n):
                t = Mzz[r, c]
                for a in range(nf):
                    t += Mzv[r, free[a]] * K[i, free[a], c]
                P[r, c] = t
        for r in range(n):
            for c in range(r + 1, n):
                t = 0.5 * (P[r, c] + P[c, r])
                P[r, c] = t
                P[c, r] = t
    return True


@numba.njit(cache=True, inline="always")
def _forward_pass(Ab, Bb, n, m, z0, v, W, K, kk, v_out, Z):
    """The plan and its states: ``v_i = K_i z_i + k_i`` on the free components (``v_i``
    itself on the fixed ones), ``z_{i+1} = Abar z_i + Bbar v_i`` from ``z_0``."""
    T = v.shape[0]
    for r in range(n):
        Z[0, r] = z0[r]
    for i in range(T):
        for j in range(m):
            if W[i, j] == 0:
                t = kk[i, j]
                for c in range(n):
                    t += K[i, j, c] * Z[i, c]
                v_out[i, j] = t
            else:
                v_out[i, j] = v[i, j]
        for r in range(n):
            t = 0.0
            for c in range(n):
                t += Ab[r, c] * Z[i, c]
            for c in range(m):
                t += Bb[r, c] * v_out[i, c]
            Z[i + 1, r] = t


@numba.njit(cache=True, inline="always")
def _gradient(Ab, Bb, Qs, Qt, S, Rb, n, m, v, Z, g, lam, lam_next):
    """``g[i] = dJ/dv_i`` by the adjoint recursion (costates ``lambda_i``), ``O(N)``.

    ``lambda_{N+1} = Q z_{N+1}``; ``g_i = S'z_i + Rb v_i + Bb' lambda_{i+1}``;
    ``lambda_i = Qs_i z_i + S v_i + Ab' lambda_{i+1}``.
    """
    T = v.shape[0]
    for r in range(n):
        t = 0.0
        for c in range(n):
            t += Qt[r, c] * Z[T, c]
        lam_next[r] = t
    for i in range(T - 1, -1, -1):
        for j in range(m):
            t = 0.0
            for r in range(n):
                t += S[r, j] * Z[i, r] + Bb[r, j] * lam_next[r]
            for c in range(m):
                t += Rb[j, c] * v[i, c]
            g[i, j] = t
        for r in range(n):
            t = 0.0
            for c in range(n):
                t += Qs[i, r, c] * Z[i, c] + Ab[c, r] * lam_next[c]
            for c in range(m):
                t += S[r, c] * v[i, c]
            lam[r] = t
        for r in range(n):
            lam_next[r] = lam[r]


@numba.njit(cache=True, inline="always")
def _eqp_dense(Hinv, y, m, v, W, v_out, g, GAA, LAA, nu, act, act_i, act_j):
    """The same step on the condensed problem ``min x'Hx/2 + f'x``, ``x = vec(v)``.

    With ``G = H^{-1}`` and ``y = G f`` computed once per solve, the working set ``A``
    (components fixed at ``xbar_A``) costs one ``|A| x |A|`` factorisation: stationarity
    ``Hx + f + E_A nu = 0`` and ``x_A = xbar_A`` give ``nu = -G_AA^{-1} (xbar_A + y_A)``,
    ``x = -y - G_{:A} nu``, and the gradient ``g = Hx + f = -E_A nu`` comes for free (zero
    on the free components).
    """
    T = v.shape[0]
    # (No integer division in the loops below: it costs more than the arithmetic here.)
    na = 0
    for i in range(T):
        for j in range(m):
            if W[i, j] != 0:
                act[na] = i * m + j
                act_i[na] = i
                act_j[na] = j
                na += 1
    for a in range(na):
        ia = act[a]
        nu[a] = -(v[act_i[a], act_j[a]] + y[ia])
        for b in range(na):
            GAA[a, b] = Hinv[ia, act[b]]
    if na > 0:
        if not _cholesky(GAA, LAA, na):
            return False
        _cholesky_solve(LAA, nu, na)
    for i in range(T):
        for j in range(m):
            g[i, j] = 0.0
    r = 0
    for i in range(T):
        for j in range(m):
            t = -y[r]
            for a in range(na):
                t -= Hinv[r, act[a]] * nu[a]
            v_out[i, j] = t
            r += 1
    for a in range(na):
        i, j = act_i[a], act_j[a]
        v_out[i, j] = v[i, j]  # exactly on the bound
        g[i, j] = -nu[a]
    return True


@numba.njit(cache=True, inline="always")
def _active_set(M, Qs, n, m, lo, hi, z0, v, W, Z, max_iter, ws, H, f):
    """Primal active-set method for the box-constrained LQ problem of one block.

    ``M`` holds the block's ``Abar, Bbar, Q (terminal), S, Rbar`` in slots 0..4 (see
    :func:`_solve_blocks`), ``Qs`` its stage weights. ``v`` (a feasible start) and ``W``
    (its working set: -1 at ``lo``, +1 at ``hi``, 0 free) are updated in place to the
    optimum, ``Z`` to its states (Riccati steps only). With a non-empty ``H`` (the inverse
    ``G`` of the condensed Hessian) and ``f = G (F z_0)`` the steps are dense ones instead.
    Each iteration: the minimiser on the working set (:func:`_eqp` or :func:`_eqp_dense`),
    then either the longest step toward it inside the box, adding the bound that blocks
    (:func:`_blocking_bound`, :func:`_step_to_bound`), or the drop of the bound with the most
    negative multiplier (:func:`_bound_to_drop`). ``ws`` holds the workspaces (allocated
    once per policy, so a solve allocates nothing). Returns ``(status, iterations)``:
    status 0 optimal on its working set, 1 iteration limit, 2 a reduced Hessian not
    positive definite. (Status 0 is not yet a certified answer: see ``_certify``.)
    """
    Ab, Bb, Qt, S, Rb = M[0], M[1], M[2], M[3], M[4]
    # Workspaces are padded to the largest block; every loop below runs to n and m only.
    vt, g, lam, lam_next = ws[0], ws[1], ws[14], ws[15]
    GAA, LAA, nu, act, act_i, act_j = ws[18], ws[19], ws[21], ws[24], ws[25], ws[26]
    dense = H.shape[0] > 0
    for it in range(max_iter):
        if dense:
            ok = _eqp_dense(H, f, m, v, W, vt, g, GAA, LAA, nu, act, act_i, act_j)
        else:
            ok = _eqp(Ab, Bb, Qs, Qt, S, Rb, n, m, z0, v, W, vt, Z, ws)
        if not ok:
            return 2, it
        alpha, bi, bj, bs = _blocking_bound(lo, hi, m, v, W, vt)
        if bi >= 0:
            _step_to_bound(lo, hi, m, v, W, vt, alpha, bi, bj, bs)
            continue
        for i in range(v.shape[0]):
            for j in range(m):
                v[i, j] = vt[i, j]
        if not dense:  # the dense step returned the gradient already
            _gradient(Ab, Bb, Qs, Qt, S, Rb, n, m, v, Z, g, lam, lam_next)
        wi, wj = _bound_to_drop(m, W, g)
        if wi < 0:
            # Optimal on this working set; the KKT conditions of the whole problem are
            # certified afterwards, in the original variables (``_certify``).
            return 0, it + 1
        W[wi, wj] = 0
    return 1, max_iter


@numba.njit(cache=True, inline="always")
def _blocking_bound(lo, hi, m, v, W, vt):
    """The longest step ``alpha <= 1`` from ``v`` toward the EQP minimiser ``vt`` that stays
    inside the box, and the bound that blocks it: ``(alpha, i, j, side)``, ``i = -1`` if
    none does (``side`` -1 lower, +1 upper). ``v, vt : (T, m)``."""
    alpha = 1.0
    bi = -1
    bj = 0
    bs = 0
    for i in range(v.shape[0]):
        for j in range(m):
            if W[i, j] != 0:
                continue
            d = vt[i, j] - v[i, j]
            if d < 0.0 and vt[i, j] < lo[j]:
                a = (lo[j] - v[i, j]) / d
                if a < alpha:
                    alpha, bi, bj, bs = a, i, j, -1
            elif d > 0.0 and vt[i, j] > hi[j]:
                a = (hi[j] - v[i, j]) / d
                if a < alpha:
                    alpha, bi, bj, bs = a, i, j, 1
    return alpha, bi, bj, bs


@numba.njit(cache=True, inline="always")
def _step_to_bound(lo, hi, m, v, W, vt, alpha, bi, bj, bs):
    """``v += alpha (vt - v)`` on the free components, then ``v_{bi, bj}`` onto its bound
    (exactly) and that bound into the working set."""
    for i in range(v.shape[0]):
        for j in range(m):
            if W[i, j] == 0:
                v[i, j] += alpha * (vt[i, j] - v[i, j])
    v[bi, bj] = lo[bj] if bs < 0 else hi[bj]
    W[bi, bj] = bs


@numba.njit(cache=True, inline="always")
def _bound_to_drop(m, W, g):
    """The working-set bound with the most negative multiplier ``mu_ij = -g_ij W_ij``:
    ``(i, j)``, ``i = -1`` if none is below ``-KKT_RTOL max |g|`` (relative: no floor, so
    the weights' common scale does not change the working set). ``g : (T, m)``."""
    scale = 0.0
    for i in range(W.shape[0]):
        for j in range(m):
            scale = max(scale, abs(g[i, j]))
    worst = -KKT_RTOL * scale
    wi = -1
    wj = 0
    for i in range(W.shape[0]):
        for j in range(m):
            if W[i, j] != 0:
                mu = -g[i, j] * W[i, j]  # >= 0 at an optimum
                if mu < worst:
                    worst, wi, wj = mu, i, j
    return wi, wj


@numba.njit(cache=True)
def _certify(A, B, Q, R, F, G, Gi, Gi_colmax, lo, hi, growth, z, U, Z, Za, V, Va, MU, VEC):
    """Certify a plan ``U`` of C-OPT(k, N) by its KKT conditions in the original variables.

    Independent of how ``U`` was found (either step, any back-end): the states are simulated
    with ``A, B`` and the stage values ``v_i = F z_i + G u_i`` recomputed
    (:func:`_plan_states`); primal feasibility, ``v`` in the box (:func:`_primal_ratio`); the
    multipliers ``mu_i`` of ``lower <= v_i <= upper`` from stationarity of the Lagrangian,
    one backward (costate) pass (:func:`_multipliers`, ``G`` is invertible); then dual
    feasibility and complementarity (:func:`_dual_ratio`: ``mu_ij > 0`` only where ``v_ij``
    sits on its upper bound, ``< 0`` only on its lower one). Every tolerance is
    :data:`CERT_RTOL` (:data:`CERT_DUAL_RTOL` for the multipliers) times the size of the
    terms the quantity is summed from, so it is relative to the problem's data.

    Shapes: ``A (n, n)``, ``B (n, m)``, ``Q (n, n)``, ``R (m, m)``, ``F (m, n)``,
    ``G, Gi (m, m)``, ``Gi_colmax (m,)`` (``max_r |Gi[r, j]|``), ``lo, hi (m,)``,
    ``growth (1,)`` (``max_k ||Abar^k||``), ``z (n,)``, ``U (T, m)``; workspaces
    ``Z, Za (T + 1, n)``, ``V, Va (T, m)``, ``MU (2, T, m)``, ``VEC (6, max(n, m))``.

    Returns
    -------
    ratio : float
        The largest residual over its tolerance (``<= 1``: certified; NaN counts as fail).
    """
    T, m = U.shape
    n = z.shape[0]
    _plan_states(A, B, F, G, z, U, Z, Za, V, Va)
    ratio = _primal_ratio(lo, hi, V, Va, 0.0)
    scale = _multipliers(A, B, Q, R, F, Gi, Gi_colmax, Z, Za, U, MU, VEC, n, m)
    tol_mu = scale * (CERT_DUAL_RTOL + CARRIED_ROUNDOFF * growth[0])
    ratio = _dual_ratio(lo, hi, V, Va, MU[0], MU[1], tol_mu, ratio)
    for i in range(T + 1):
        for r in range(n):
            if not np.isfinite(Z[i, r]):
                ratio = np.inf
    return ratio


@numba.njit(cache=True, inline="always")
def _plan_states(A, B, F, G, z, U, Z, Za, V, Va):
    """The plan's states ``z_{i+1} = A z_i + B u_i`` into ``Z (T + 1, n)`` and stage values
    ``v_i = F z_i + G u_i`` into ``V (T, m)``, with the sizes of their terms: ``Za`` the
    states recursion in absolute values (``zbar_{i+1} = |A| zbar_i + |B||u_i|``, which bounds
    the round-off carried along) and ``Va = |F| zbar_i + |G||u_i|``."""
    T, m = U.shape
    n = z.shape[0]
    for r in range(n):
        Z[0, r] = z[r]
        Za[0, r] = abs(z[r])
    for i in range(T):
        for j in range(m):
            t = 0.0
            ta = 0.0
            for c in range(n):
                t += F[j, c] * Z[i, c]
                ta += abs(F[j, c]) * Za[i, c]
            for c in range(m):
                t += G[j, c] * U[i, c]
                ta += abs(G[j, c]) * abs(U[i, c])
            V[i, j] = t
            Va[i, j] = ta
        for r in range(n):
            t = 0.0
            ta = 0.0
            for c in range(n):
                t += A[r, c] * Z[i, c]
                ta += abs(A[r, c]) * Za[i, c]
            for c in range(m):
                t += B[r, c] * U[i, c]
                ta += abs(B[r, c]) * abs(U[i, c])
            Z[i + 1, r] = t
            Za[i + 1, r] = ta


@numba.njit(cache=True, inline="always")
def _primal_ratio(lo, hi, V, Va, ratio):
    """``ratio`` raised to the largest bound violation of ``V (T, m)`` over its tolerance,
    per component (thin gates: relative to that component's terms, ``Va`` + the bound)."""
    T, m = V.shape
    for i in range(T):
        for j in range(m):
            if np.isfinite(lo[j]):
                tol = CERT_RTOL * (Va[i, j] + abs(lo[j]))
                if lo[j] - V[i, j] > 0.0:
                    ratio = max(ratio, (lo[j] - V[i, j]) / tol)
            if np.isfinite(hi[j]):
                tol = CERT_RTOL * (Va[i, j] + abs(hi[j]))
                if V[i, j] - hi[j] > 0.0:
                    ratio = max(ratio, (V[i, j] - hi[j]) / tol)
    return ratio


@numba.njit(cache=True, inline="always")
def _multipliers(A, B, Q, R, F, Gi, Gi_colmax, Z, Za, U, MU, VEC, n, m):
    """The bound multipliers ``mu_i`` by the costate recursion, into ``MU[0] (T, m)``::

        lambda_{N+1} = Q z_{N+1},
        mu_i = -G^{-T} (R u_i + B' lambda_{i+1}),
        lambda_i = Q z_i + F' mu_i + A' lambda_{i+1},

    and into ``MU[1]`` the sums of the absolute terms each ``mu_ij`` is carried from
    (through the whole recursion). Returns the multipliers' size scale, the largest
    ``|G^{-T}| (|R||u_i| + |B'||lambda_{i+1}|)`` over the plan. ``VEC`` holds the costates.
    """
    T = U.shape[0]
    lam, la, lam2, la2 = VEC[0, :n], VEC[1, :n], VEC[2, :n], VEC[3, :n]
    r_, ra = VEC[4, :m], VEC[5, :m]
    mu, mua = MU[0], MU[1]
    for r in range(n):
        t = 0.0
        ta = 0.0
        for c in range(n):
            t += Q[r, c] * Z[T, c]
            ta += abs(Q[r, c]) * Za[T, c]
        lam[r] = t
        la[r] = ta
    scale = 0.0  # the terms at each step
    for i in range(T - 1, -1, -1):
        scale = _stage_multipliers(B, R, Gi, Gi_colmax, U, i, lam, la, r_, ra, n, m, scale)
        for j in range(m):
            t = 0.0
            ta = 0.0
            for c in range(m):
                t -= Gi[c, j] * r_[c]
                ta += abs(Gi[c, j]) * ra[c]
            mu[i, j] = t
            mua[i, j] = ta
        _costate_step(A, Q, F, Z, Za, mu, mua, i, lam, la, lam2, la2, n, m)
    return scale


@numba.njit(cache=True, inline="always")
def _stage_multipliers(B, R, Gi, Gi_colmax, U, i, lam, la, r_, ra, n, m, scale):
    """``r_ = R u_i + B' lambda_{i+1}`` ``(m,)`` (``mu_i = -G^{-T} r_``) and the sizes of its
    terms ``ra``; returns ``scale`` raised to this stage's ``max_j Gi_colmax[j] (|R||u_i| +
    |B' lambda_{i+1}|)_j``."""
    for j in range(m):
        t = 0.0
        ta = 0.0
        for c in range(m):
            t += R[j, c] * U[i, c]
            ta += abs(R[j, c]) * abs(U[i, c])
        r_[j] = t
        ra[j] = ta
        local = ta
        for c in range(n):
            r_[j] += B[c, j] * lam[c]
            ra[j] += abs(B[c, j]) * la[c]
            local += abs(B[c, j] * lam[c])
        scale = max(scale, local * Gi_colmax[j])
    return scale


@numba.njit(cache=True, inline="always")
def _costate_step(A, Q, F, Z, Za, mu, mua, i, lam, la, lam2, la2, n, m):
    """One costate back: ``lambda_i = Q z_i + F' mu_i + A' lambda_{i+1}`` overwrites ``lam``
    ``(n,)``, the sizes of its terms overwrite ``la`` (``lam2, la2`` are scratch)."""
    for r in range(n):
        t = 0.0
        ta = 0.0
        for c in range(n):
            t += Q[r, c] * Z[i, c] + A[c, r] * lam[c]
            ta += abs(Q[r, c]) * Za[i, c] + abs(A[c, r]) * la[c]
        for c in range(m):
            t += F[c, r] * mu[i, c]
            ta += abs(F[c, r]) * mua[i, c]
        lam2[r] = t
        la2[r] = ta
    for r in range(n):
        lam[r] = lam2[r]
        la[r] = la2[r]


@numba.njit(cache=True, inline="always")
def _dual_ratio(lo, hi, V, Va, mu, mua, tol_mu, ratio):
    """``ratio`` raised by dual feasibility and complementarity of ``mu (T, m)``.

    A multiplier beyond its tolerance must sit on the bound it pushes against (within
    :data:`CERT_RTOL` of ``Va`` + the bound); NaN fails. Each tolerance is ``tol_mu`` (the
    scale times :data:`CERT_DUAL_RTOL`, plus :data:`CARRIED_ROUNDOFF` times the growth of
    ``Abar``) plus a round-off floor, :data:`CARRIED_ROUNDOFF` times ``mua_ij``, the sum of
    the absolute terms ``mu_ij`` is carried from (the a-priori bound of a computed sum's
    error): with ``R << Q`` and a (near) unconstrained plan the multipliers are ~0, the
    terms' scale is ``|R u|``, and the costates' cancellation of ``Q z`` terms alone leaves
    ``eps |Q||z|``, far above ``CERT_DUAL_RTOL |R|``.
    """
    T, m = V.shape
    for i in range(T):
        for j in range(m):
            tol_ij = tol_mu + CARRIED_ROUNDOFF * mua[i, j]
            if mu[i, j] > tol_ij:  # pushes v_ij down: only allowed on the upper bound
                gap = hi[j] - V[i, j]
                tol = CERT_RTOL * (Va[i, j] + (abs(hi[j]) if np.isfinite(hi[j]) else 0.0))
                if not gap <= tol:
                    ratio = max(ratio, min(mu[i, j] / tol_ij, gap / tol))
            elif mu[i, j] < -tol_ij:  # pushes v_ij up: only on the lower bound
                gap = V[i, j] - lo[j]
                tol = CERT_RTOL * (Va[i, j] + (abs(lo[j]) if np.isfinite(lo[j]) else 0.0))
                if not gap <= tol:
                    ratio = max(ratio, min(-mu[i, j] / tol_ij, gap / tol))
            elif not abs(mu[i, j]) <= tol_ij:  # NaN
                ratio = np.inf
    return ratio


@numba.njit(cache=True, inline="always")
def _solve_blocks(mats, Qs, bounds, index, v, W, z, U, max_iter, w1, w2, w3, wi, Hd, Fd, Mu, Nu):
    """Solve every block from ``z``, write ``U``, shift each warm start by one stage.

    Packed per block ``b`` (padded to the largest block): ``mats[b]`` holds ``Abar, Bbar,
    Q (terminal), S, Rbar, G^{-1}, G^{-1} F`` in slots 0..6; ``Qs[b]`` the stage weights;
    ``bounds[b]`` lower and upper; ``index[b] = (n_b, m_b, state indices.., input indices..)``.
    Dense mode (``Hd`` non-empty): ``Hd[b] = G = H^{-1}`` and ``Fd[b] = G F`` of the
    condensed cost ``x'Hx/2 + (F z_b)'x`` (so ``G f = Fd[b] z_b``) and ``Mu[b], Nu[b]``
    the actions ``vec(u_b) = Mu x + Nu z_b``. Per block: its states ``z_b``, the active-set
    method (:func:`_active_set`), the actions from the optimal ``v``
    (:func:`_actions_condensed` or :func:`_actions_riccati`), the warm start shifted
    (:func:`_shift_warm_start`).
    Returns ``(status, iterations)``; the first non-zero block status stops the solve.
    """
    T = U.shape[0]
    nx = mats.shape[2]
    dense = Hd.shape[1] > 0
    ws = _carve(w1, w2, w3, wi, T, nx, Hd.shape[1])
    Z, z0, fd = ws[16], ws[17], ws[22]
    total = 0
    for b in range(mats.shape[0]):
        n = index[b, 0]
        m = index[b, 1]
        for r in range(n):
            z0[r] = z[index[b, 2 + r]]
        Tm = T * m if dense else 0
        for r in range(Tm):  # G f = Fd[b] z_b
            t = 0.0
            for c in range(n):
                t += Fd[b, r, c] * z0[c]
            fd[r] = t
        lo, hi, Hb = bounds[b, 0], bounds[b, 1], Hd[b, :Tm, :Tm]
        status, its = _active_set(
            mats[b], Qs[b], n, m, lo, hi, z0, v[b], W[b], Z, max_iter, ws, Hb, fd
        )
        total += its
        if status != 0:
            return status, total
        inputs = index[b, 2 + nx :]
        if dense:
            _actions_condensed(Mu[b], Nu[b], v[b], z0, n, m, inputs, U)
        else:
            _actions_riccati(mats[b], v[b], Z, n, m, inputs, U)
        _shift_warm_start(v[b], W[b], m)
    return 0, total


@numba.njit(cache=True, inline="always")
def _actions_condensed(Mu, Nu, v, z0, n, m, inputs, U):
    """``vec(u) = Mu vec(v) + Nu z_b`` into the block's columns ``inputs`` of ``U (T, m)``.

    (``u_i`` depends on ``v_0 .. v_i`` only: ``Mu`` is block lower triangular.)
    """
    r = 0
    for i in range(U.shape[0]):
        for j in range(m):
            t = 0.0
            c = 0
            for i2 in range(i + 1):
                for j2 in range(m):
                    t += Mu[r, c] * v[i2, j2]
                    c += 1
            for c2 in range(n):
                t += Nu[r, c2] * z0[c2]
            U[i, inputs[j]] = t
            r += 1


@numba.njit(cache=True, inline="always")
def _actions_riccati(M, v, Z, n, m, inputs, U):
    """``u_i = G^{-1} v_i - G^{-1} F z_i`` along the states ``Z`` of the forward pass, into
    the block's columns ``inputs`` of ``U (T, m)`` (``M[5] = G^{-1}``, ``M[6] = G^{-1} F``)."""
    for i in range(U.shape[0]):
        for j in range(m):
            t = 0.0
            for c in range(m):
                t += M[5, j, c] * v[i, c]
            for c in range(n):
                t -= M[6, j, c] * Z[i, c]
            U[i, inputs[j]] = t


@numba.njit(cache=True, inline="always")
def _shift_warm_start(v, W, m):
    """Receding horizon: the next problem starts from this plan and working set, one stage
    on (``v, W : (T, m)``; the last stage keeps its values)."""
    for i in range(v.shape[0] - 1):
        for j in range(m):
            v[i, j] = v[i + 1, j]
            W[i, j] = W[i + 1, j]


@numba.njit(cache=True)
def _solve_certified(head, z, U, tail, problem, cert):
    """:func:`_solve_blocks` then ``_certify`` in one compiled call (a solve is a few
    microseconds: one dispatch, not two). Returns ``(status, iterations, ratio)``; ``ratio``
    is ``inf`` when the step failed."""
    mats, Qs, bounds, index, v, W = head
    max_iter, w1, w2, w3, wi, Hd, Fd, Mu, Nu = tail
    status, its = _solve_blocks(
        mats, Qs, bounds, index, v, W, z, U, max_iter, w1, w2, w3, wi, Hd, Fd, Mu, Nu
    )
    if status != 0:
        return status, its, np.inf
    A, B, Q, R, F, G, Gi, Gi_colmax, lo, hi, growth = problem
    Z, Za, V, Va, MU, VEC = cert
    return (
        status,
        its,
        _certify(A, B, Q, R, F, G, Gi, Gi_colmax, lo, hi, growth, z, U, Z, Za, V, Va, MU, VEC),
    )


def _workspaces(T: int, n: int, dense: int) -> tuple[np.ndarray, ...]:
    """The buffers :func:`_carve` cuts a solve's scratch arrays from (allocated once).

    Returns ``(w1, w2, w3, wi)``: vectors, matrices (rows stacked, ``max(n, dense)``
    columns), the gains ``K`` of shape ``(T, n, n)`` and integer indices.
    """
    cols = max(n, dense, 1)
    rows = 3 * T + (T + 1) + 6 * n + 2 * dense
    return (
        np.zeros(7 * n + 3 * dense),
        np.zeros((rows, cols)),
        np.zeros((T, n, n)),
        np.zeros(n + 3 * dense, dtype=np.int64),
    )


@numba.njit(cache=True)
def _carve(w1, w2, w3, wi, T, n, dense):
    """Every scratch array of a solve as slices of buffers allocated once per policy.

    (Slices, not reshapes: a reshape costs more than a small solve's arithmetic. A few
    buffers, not many arrays or a jitclass: compiled code taking them can be cached on disk,
    and a solve allocates nothing.)
    """
    r = 0
    vt = w2[r : r + T, :n]
    r += T
    g = w2[r : r + T, :n]
    r += T
    kk = w2[r : r + T, :n]
    r += T
    Z = w2[r : r + T + 1, :n]
    r += T + 1
    P = w2[r : r + n, :n]
    r += n
    Mzz = w2[r : r + n, :n]
    r += n
    Mzv = w2[r : r + n, :n]
    r += n
    Mvv = w2[r : r + n, :n]
    r += n
    Mff = w2[r : r + n, :n]
    r += n
    Lff = w2[r : r + n, :n]
    r += n
    GAA = w2[r : r + dense, :dense]
    r += dense
    LAA = w2[r : r + dense, :dense]
    p = w1[0:n]
    rhs = w1[n : 2 * n]
    cz = w1[2 * n : 3 * n]
    cv = w1[3 * n : 4 * n]
    lam = w1[4 * n : 5 * n]
    lam2 = w1[5 * n : 6 * n]
    z0 = w1[6 * n : 7 * n]
    y = w1[7 * n : 7 * n + dense]
    nu = w1[7 * n + dense : 7 * n + 2 * dense]
    fd = w1[7 * n + 2 * dense : 7 * n + 3 * dense]
    K = w3
    free = wi[:n]
    act = wi[n : n + dense]
    act_i = wi[n + dense : n + 2 * dense]
    act_j = wi[n + 2 * dense : n + 3 * dense]
    # fmt: off
    return (vt, g, K, kk, P, p, Mzz, Mzv, Mvv, Mff, Lff, rhs, cz, cv, lam, lam2, Z, z0,
            GAA, LAA, y, nu, fd, free, act, act_i, act_j)
    # fmt: on


def _condensed_block(M: np.ndarray, Qs: np.ndarray, n: int, m: int):
    """Condensed form of one block's box-constrained LQ problem in ``x = vec(v)``.

    With ``Z = Phi z_0 + Gamma x`` (stages 0 .. T), the cost
    ``sum_i z_i'Qs_i z_i / 2 + z_i'S v_i + v_i'Rbar v_i / 2 + z_T'Q z_T / 2`` is
    ``x'Hx/2 + (Fz z_0)'x + const``, and the actions are ``vec(u) = Mu x + Nu z_0``.

    Returns
    -------
    H : (T m, T m) array
    Fz : (T m, n) array
    Mu : (T m, T m) array
    Nu : (T m, n) array
    """
    Ab, Bb, Qt, S, Rb, Gi, GiF = (
        M[k, :r, :c]
        for k, (r, c) in enumerate([(n, n), (n, m), (n, n), (n, m), (m, m), (m, m), (m, n)])
    )
    T = Qs.shape[0]
    Phi = np.zeros(((T + 1) * n, n))
    Gamma = np.zeros(((T + 1) * n, T * m))
    powers = [np.eye(n)]
    for _ in range(T):
        powers.append(Ab @ powers[-1])
    impulse = [P @ Bb for P in powers]  # Abar^d Bbar: the effect of v_l on z_{l+1+d}
    for i in range(T + 1):
        Phi[i * n : (i + 1) * n] = powers[i]
        for l in range(i):
            Gamma[i * n : (i + 1) * n, l * m : (l + 1) * m] = impulse[i - 1 - l]
    Qbig = scipy.linalg.block_diag(*[Qs[i, :n, :n] for i in range(T)], Qt)
    Sbig = np.zeros(((T + 1) * n, T * m))
    for i in range(T):
        Sbig[i * n : (i + 1) * n, i * m : (i + 1) * m] = S
    Rbig = np.kron(np.eye(T), Rb)
    H = Gamma.T @ Qbig @ Gamma + Gamma.T @ Sbig + Sbig.T @ Gamma + Rbig
    Fz = (Gamma.T @ Qbig + Sbig.T) @ Phi
    GiFbig = np.kron(np.eye(T), GiF)
    Mu = np.kron(np.eye(T), Gi) - GiFbig @ Gamma[: T * n]
    Nu = -GiFbig @ Phi[: T * n]
    return 0.5 * (H + H.T), Fz, Mu, Nu


def _gate_arrays(constraint: StageConstraint | None, n: int, m: int):
    """``(F (m, n), G (m, m), lower (m,), upper (m,))`` of the stage constraint, checked: ``G``
    square and invertible, ``lower <= upper``; none is ``F = 0, G = I`` and an infinite box.
    """
    if constraint is None:
        return np.zeros((m, n)), np.eye(m), np.full(m, -np.inf), np.full(m, np.inf)
    F = np.asarray(constraint.F, dtype=float)
    G = np.asarray(constraint.G, dtype=float)
    lo = np.asarray(constraint.lower, dtype=float)
    hi = np.asarray(constraint.upper, dtype=float)
    if G.shape != (m, m) or F.shape != (m, n) or lo.shape != (m,) or hi.shape != (m,):
        raise InputError(
            "solver",
            "the 'riccati' solver needs one constraint row per action (G square)",
        )
    if np.linalg.cond(G) > 1e12:
        raise InputError("solver", "the 'riccati' solver needs G invertible")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise InputError("constraint", "lower must be <= upper")
    return F, G, lo, hi


def _growth(Ab: np.ndarray, steps: int) -> float:
    """``max(1, max_{k=1..steps} ||Abar^k||_2)``, the closed loop's growth over the horizon
    (the certificate's round-off floor, :data:`CARRIED_ROUNDOFF`)."""
    power, growth = np.eye(Ab.shape[0]), 1.0
    for _ in range(steps):
        power = Ab @ power
        growth = max(growth, float(np.linalg.norm(power, 2)))
    return growth


def _in_stage_values(B, Q, R, F, Gi, steps: int):
    """The box-constrained LQ problem in ``v_i = F z_i + G u_i`` (the module docstring).

    Returns ``Bbar = B G^{-1} (n, m)``, ``Rbar = G^{-T} R G^{-1} (m, m)``, the cross weight
    ``S = -F' Rbar (n, m)``, ``F' Rbar F (n, n)`` and the stage weights ``Qs (steps, n, n)``.
    """
    Bb = B @ Gi
    Rb = Gi.T @ R @ Gi
    S = -F.T @ Rb
    QF = F.T @ Rb @ F
    # Stage i weighs z_i with Q for i >= 1 (the term of z_{i} from step i-1), and always
    # with F' Rbar F from u_i; z_{N+1} gets Q alone.
    Qs = np.array([QF + (Q if i > 0 else 0.0) for i in range(steps)])
    return Bb, Rb, S, QF, Qs


def _coupling(Ab, Bb, Q, QF, S, Rb, Gi, F) -> np.ndarray:
    """The ``(n + m, n + m)`` boolean pattern of which states and inputs interact (through
    the dynamics, the weights or the gate), whose components are the independent blocks."""
    n, m = Bb.shape
    coupling = np.zeros((n + m, n + m), dtype=bool)
    coupling[:n, :n] = (Ab != 0) | (Ab.T != 0) | (Q != 0) | (QF != 0)
    coupling[:n, n:] = (Bb != 0) | (S != 0) | ((Gi @ F).T != 0)
    coupling[n:, :n] = coupling[:n, n:].T
    coupling[n:, n:] = (Rb != 0) | (Gi != 0) | (Gi.T != 0)
    return coupling


def _components(coupling: np.ndarray, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Connected components of a symmetric coupling pattern over ``n`` states + inputs."""
    size = coupling.shape[0]
    label = -np.ones(size, dtype=int)
    comps = []
    for seed in range(size):
        if label[seed] >= 0:
            continue
        stack, members = [seed], []
        label[seed] = seed
        while stack:
            a = stack.pop()
            members.append(a)
            for b in np.nonzero(coupling[a])[0]:
                if label[b] < 0:
                    label[b] = seed
                    stack.append(b)
        members = np.array(sorted(members))
        comps.append((members[members < n], members[members >= n] - n))
    return comps


class RiccatiMPC:
    """C-OPT(k, N) by a warm-started primal active-set method on Riccati recursions.

    Same problem and interface as :class:`~illusion.solvers.condensed.MPCPolicy` (cost of eq.
    C-OPT pairing ``z_{i+1}`` with ``u_i``, ``N + 1`` decision steps, Algorithm 1), for stage
    constraints with a square invertible ``G`` (or none).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Q : (n,) or (n, n) array_like
        Symmetric positive definite weight on ``z_{i+1}``.
    R : (m,) or (m, m) array_like
        Symmetric positive definite weight on ``u_i``.
    horizon : int
        ``N >= 0``.
    constraint : StageConstraint or None
        ``lower <= F z_i + G u_i <= upper`` with ``G`` of shape ``(m, m)``, invertible.
    method : {"auto", "condensed", "riccati"}
        How each active-set step is solved: a precomputed inverse of the condensed Hessian
        (fastest for short, well-conditioned horizons), or a Riccati recursion (``O(N)``,
        for long or ill-conditioned ones). ``"auto"`` picks by size
        (:data:`DENSE_MAX_VARIABLES`) and by the condensed Hessian's condition number
        (:data:`DENSE_COND_MAX`). Either answer is certified, with fallbacks.

    Attributes
    ----------
    blocks : int
        How many independent parts the problem split into (2 for the paper's).
    method : str
        ``"condensed"`` or ``"riccati"``, as chosen.
    answered_by : str
        Which method gave the last certified answer (the step, or a fallback: ``"riccati"``,
        ``"daqp"``).
    iterations : int
        Active-set iterations of the last solve (all blocks).
    """

    def __init__(
        self,
        A,
        B,
        Q,
        R,
        horizon: int,
        constraint: StageConstraint | None = None,
        method: str = "auto",
    ):
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        n, m = B.shape
        if A.shape != (n, n):
            raise InputError("A", f"expected shape {(n, n)}, got {A.shape}")
        Q, R = weight_pair(Q, R, n, m)
        # The argmin does not depend on the weights' common scale: divide it out by a power
        # of two (exact), so that every tolerance below sees weights of size ~1.
        weight_scale = _power_of_two(max(np.linalg.norm(Q, 2), np.linalg.norm(R, 2)))
        Q, R = Q / weight_scale, R / weight_scale
        self.horizon = check_horizon(horizon)
        self.n_state, self.n_action = n, m
        steps = self.horizon + 1
        F, G, lo, hi = _gate_arrays(constraint, n, m)
        self.constraint = constraint
        Gi = np.linalg.inv(G)
        Ab = A - B @ Gi @ F
        self._set_certificate(A, B, Q, R, F, G, Gi, lo, hi, _growth(Ab, steps), steps)
        self._fallbacks: list | None = None  # made on the first certificate failure
        self.answered_by = ""
        Bb, Rb, S, QF, Qs = _in_stage_values(B, Q, R, F, Gi, steps)
        coupling = _coupling(Ab, Bb, Q, QF, S, Rb, Gi, F)
        comps = [(xs, us) for xs, us in _components(coupling, n) if len(us) > 0]
        self.blocks = len(comps)
        self._pack(comps, Ab, Bb, Qs, Q, S, Rb, Gi, Gi @ F, lo, hi, steps, method)
        self._max_iter = 20 * steps * m + 50
        # The kernel's arguments around (z, U), gathered once: a solve is a few microseconds.
        self._head = (self._mats, self._Qs, self._bounds, self._index, self._v, self._W)
        self._tail = (self._max_iter, *self._work, self._Hd, self._Fd, self._Mu, self._Nu)
        self._z_shape, self._U_shape = (n,), (steps, m)
        self.iterations = 0
        self.last_solution: np.ndarray | None = None

    def _set_certificate(self, A, B, Q, R, F, G, Gi, lo, hi, growth, steps) -> None:
        """The original problem, for the certificate (``_certify``) and the fallbacks,
        and the certificate's workspaces (allocated once: it allocates nothing)."""
        n, m = B.shape
        Gi_colmax = np.max(np.abs(Gi), axis=0)
        self._problem = (A, B, Q, R, F, G, Gi, Gi_colmax, lo, hi, np.array([growth]))
        self._cert_work = (np.empty((steps + 1, n)), np.empty((steps + 1, n)))
        self._cert_work += (np.empty((steps, m)), np.empty((steps, m)))
        self._cert_work += (np.empty((2, steps, m)), np.empty((6, max(n, m))))

    def _pack(self, comps, Ab, Bb, Qs, Qt, S, Rb, Gi, GiF, lo, hi, steps, method) -> None:
        """Pad every block's matrices into a few arrays, for one compiled call per solve."""
        nb = len(comps)
        nx = max(max(len(xs), len(us)) for xs, us in comps)
        self._mats = np.zeros((nb, 7, nx, nx))
        self._Qs = np.zeros((nb, steps, nx, nx))
        self._bounds = np.zeros((nb, 2, nx))
        self._index = np.zeros((nb, 2 + 2 * nx), dtype=np.int64)
        slots = ((Ab, "xx"), (Bb, "xu"), (Qt, "xx"), (S, "xu"), (Rb, "uu"), (Gi, "uu"), (GiF, "ux"))
        for b, (xs, us) in enumerate(comps):
            rows = {"x": xs, "u": us}
            for k, (full, (r, c)) in enumerate(slots):
                block = full[np.ix_(rows[r], rows[c])]
                self._mats[b, k, : block.shape[0], : block.shape[1]] = block
            self._Qs[b, :, : len(xs), : len(xs)] = Qs[:, xs][:, :, xs]
            self._bounds[b, 0, : len(us)] = lo[us]
            self._bounds[b, 1, : len(us)] = hi[us]
            self._index[b, :2] = len(xs), len(us)
            self._index[b, 2 : 2 + len(xs)] = xs
            self._index[b, 2 + nx : 2 + nx + len(us)] = us
        if method not in ("auto", "condensed", "riccati"):
            raise InputError("solver", f"unknown method {method!r}")
        size = self._choose_step(comps, steps, nx, method)
        self._work = _workspaces(steps, nx, size)
        # Warm start: the last optimum and its working set (shifted one stage per solve).
        self._v = np.zeros((nb, steps, nx))
        self._W = np.zeros((nb, steps, nx), dtype=np.int8)
        self.reset()

    def _choose_step(self, comps, steps: int, nx: int, method: str) -> int:
        """The step method (:attr:`method`; ``"auto"`` by size and conditioning) and, for the
        condensed step, each block's ``G = H^{-1}``, ``G Fz``, ``Mu``, ``Nu`` of
        :func:`_condensed_block` padded into ``_Hd, _Fd, _Mu, _Nu``. Returns the condensed
        problems' padded size ``steps * nx`` (0 for the Riccati step)."""
        nb = len(comps)
        # Short, well-conditioned horizons: condensed per-block problems (dense Cholesky);
        # long or ill-conditioned ones: the Riccati recursion.
        condensed = []
        if method == "condensed" or (method == "auto" and steps * nx <= DENSE_MAX_VARIABLES):
            condensed = [
                _condensed_block(self._mats[b], self._Qs[b], len(xs), len(us))
                for b, (xs, us) in enumerate(comps)
            ]
        if method == "auto":
            conds = [np.linalg.cond(H) for H, *_ in condensed]
            well = bool(condensed) and max(conds) <= DENSE_COND_MAX
            method = "condensed" if well else "riccati"
        self.method = method
        size = steps * nx if self.method == "condensed" else 0
        self._Hd = np.zeros((nb, size, size))
        self._Fd = np.zeros((nb, size, nx))
        self._Mu = np.zeros((nb, size, size))
        self._Nu = np.zeros((nb, size, nx))
        if size:
            for b, (xs, _us) in enumerate(comps):
                H, Fz, Mu, Nu = condensed[b]
                k, n_b = H.shape[0], len(xs)
                try:
                    G = np.linalg.inv(H)
                except np.linalg.LinAlgError:
                    raise NumericalError(
                        "the condensed Hessian is singular to working precision "
                        "(use the Riccati step)"
                    ) from None
                self._Hd[b, :k, :k], self._Fd[b, :k, :n_b] = G, G @ Fz
                self._Mu[b, :k, :k], self._Nu[b, :k, :n_b] = Mu, Nu
        return size

    def solve(self, z: np.ndarray) -> np.ndarray:
        """Solve C-OPT(k, N) from ``z_k``; ``z : (n,) array`` -> ``U : (N + 1, m) array``.

        Every answer is certified (``_certify``: stationarity, primal and dual
        feasibility, complementarity, in the original variables). An answer that fails is
        not returned: the Riccati step (after a condensed one), then DAQP on the condensed
        QP in the actions, are tried in turn, each certified the same way.
        :attr:`answered_by` names the one that answered.

        Raises
        ------
        NumericalError
            No method gave a certified answer.
        """
        if not (isinstance(z, np.ndarray) and z.dtype == np.float64):
            z = np.asarray(z, dtype=float)
        if z.shape != self._z_shape:
            raise ValueError(f"z must be a ({self.n_state},) array, got shape {z.shape}")
        U = np.empty(self._U_shape)
        status, self.iterations, ratio = _solve_certified(
            self._head, z, U, self._tail, self._problem, self._cert_work
        )
        if ratio <= 1.0:
            self.answered_by = self.method
            self.last_solution = U
            return U
        if not np.all(np.isfinite(z)):
            raise NumericalError(f"the riccati C-OPT solver got a non-finite state {z}")
        if status == 0:
            why = f"{self.method} step: KKT residual {ratio:.3g} x tolerance"
        else:
            why = (
                f"{self.method} step: "
                + {
                    1: "no convergence",
                    2: "a reduced Hessian is not positive definite",
                }[status]
            )
        self.reset()  # the failed working set must not warm-start the next solve
        return self._fall_back(z, [why])

    def _fall_back(self, z: np.ndarray, failures: list[str]) -> np.ndarray:
        """The first certified answer of the fallbacks, or a NumericalError naming all."""
        if self._fallbacks is None:
            self._fallbacks = self._make_fallbacks()
        for name, policy in self._fallbacks:
            try:
                U = np.asarray(policy.solve(z), dtype=float).reshape(self._U_shape)
            except NumericalError as exc:  # InfeasibleError too: G invertible, never real
                failures.append(f"{name}: {exc}")
                continue
            ratio = _certify(*self._problem, z, U, *self._cert_work)
            if ratio <= 1.0:
                self.answered_by = name
                self.last_solution = U
                return U
            failures.append(f"{name}: KKT residual {ratio:.3g} x tolerance")
        raise NumericalError(
            "the riccati C-OPT solver found no certified answer (" + "; ".join(failures) + ")"
        )

    def _make_fallbacks(self) -> list[tuple[str, object]]:
        """The Riccati step (if this one is condensed), then DAQP in the actions."""
        from illusion.solvers.condensed import MPCPolicy

        A, B, Q, R, F, G, _, _, lo, hi, _ = self._problem
        constraint = None if self.constraint is None else StageConstraint(F, G, lo, hi)
        fallbacks: list[tuple[str, object]] = []
        if self.method == "condensed":
            fallbacks.append(
                ("riccati", _Step(A, B, Q, R, self.horizon, constraint, method="riccati"))
            )
        fallbacks.append(("daqp", MPCPolicy(A, B, Q, R, self.horizon, constraint, "daqp")))
        return fallbacks

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """The action ``u_k`` of Algorithm 1, ``(m,)`` array."""
        return self.solve(z)[0]

    def fresh(self) -> RiccatiMPC:
        """A solver of the same problem with its own warm start and workspaces (cold, as if
        just built): the matrices, which a solve never changes, are shared; what a solve
        writes (the working set, the scratch arrays) is the copy's own."""
        other = copy.copy(self)
        other._v = np.empty_like(self._v)
        other._W = np.empty_like(self._W)
        other._work = tuple(np.empty_like(a) for a in self._work)
        other._cert_work = tuple(np.empty_like(a) for a in self._cert_work)
        other._head = (self._mats, self._Qs, self._bounds, self._index, other._v, other._W)
        other._tail = (self._max_iter, *other._work, self._Hd, self._Fd, self._Mu, self._Nu)
        other._fallbacks = None
        other.answered_by = ""
        other.iterations = 0
        other.last_solution = None
        other.reset()
        return other

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from an empty working set)."""
        self._v[:] = np.clip(0.0, self._bounds[:, :1, :], self._bounds[:, 1:, :])
        self._W[:] = 0


class _Step(RiccatiMPC):
    """One step method alone: its answers are not certified here (the caller certifies)."""

    def solve(self, z: np.ndarray) -> np.ndarray:
        U = np.empty(self._U_shape)
        status, self.iterations = _solve_blocks(*self._head, z, U, *self._tail)
        if status != 0:
            self.reset()
            raise NumericalError(f"{self.method} step failed (status {status})")
        return U


def _power_of_two(x: float) -> float:
    """The power of two nearest ``x > 0`` (dividing by it is exact)."""
    if not (np.isfinite(x) and x > 0.0):
        raise InputError("Q", f"weights must be finite and positive, got size {x}")
    return float(np.ldexp(1.0, int(np.frexp(x)[1]) - 1))
