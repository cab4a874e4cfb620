"""The paper's equations as plain numpy functions (no Drake, no state).

Paper: Nasiri & Wang, "Admittance Control for Adaptive Remote Center of Motion in
Robotic Laparoscopic Surgery". Equation labels below are the paper's LaTeX labels
(e.g. ``eq:def_RCM``) with their number in order of appearance where it is useful.

Conventions (docs/conventions.md): every vector is in the world frame W;
``d_ins = x_ins - x_ee``; ``n = d_ins / |d_ins|``; ``x_rcm = x_ee + eta d_ins``;
``f_rcm`` is the force BY the patient's body ON the shaft at the RCM; ``(f_b, m_b)`` is
the force and moment exerted on the tool at the IDM base, the moment taken about
``x_ee``, such that ``f_b + sum(f_ext) = 0`` and ``m_b + sum(r x f_ext) = 0`` for a
massless tool at rest (``r`` measured from ``x_ee``).

Generalised velocities of the augmented IK are ordered ``[qdot (n); etadot]``; with a
7-joint arm that is 8 columns and ``e_8`` is the eta direction.

Two kinds of function. The blocks call the fast forms, on Python floats (numpy's
per-call cost dominates at this size): :func:`gamma_hat`, :func:`admittance_velocity`,
:func:`case2_estimate_floats`, :func:`redundancy_resolution_eta` (and the 3-vector
helpers). The others are REFERENCE FORMS, the equations as the paper writes them in
numpy, which the tests check the blocks and the fast forms against (marked so in
their docstrings): :func:`x_rcm`, :func:`rcm_jacobian`, :func:`total_jacobian`,
:func:`omega`, :func:`case1_estimate`, :func:`gamma_matrix`, :func:`case2_prior`,
:func:`case2_estimate_pinv`, :func:`case2_estimate`, :func:`redundancy_resolution`,
:func:`null_space_vector`, :func:`skew`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "skew",
    "x_rcm",
    "rcm_jacobian",
    "total_jacobian",
    "omega",
    "admittance_velocity",
    "gamma_hat",
    "case1_estimate",
    "gamma_matrix",
    "case2_prior",
    "case2_estimate_pinv",
    "case2_estimate",
    "case2_estimate_floats",
    "redundancy_resolution",
    "redundancy_resolution_eta",
    "null_space_vector",
]


# -- fast small linear algebra -------------------------------------------------
# numpy's public np.linalg wrappers cost ~8 us per call on 6 x 6 matrices, mostly in
# Python argument handling; the control loop calls one eigvalsh and one solve per
# step. The same LAPACK gufuncs are reached directly when this numpy exposes them
# (checked against the public functions at import), else the public functions are
# used. Both paths compute the same thing.
def _public_eigvalsh(A):
    return np.linalg.eigvalsh(A)


def _public_solve(A, b):
    return np.linalg.solve(A, b)


try:  # pragma: no branch
    from numpy.linalg import _umath_linalg as _ul

    def _fast_eigvalsh(A):
        return _ul.eigvalsh_lo(A, signature="d->d")

    def _fast_solve(A, b):
        return _ul.solve1(A, b, signature="dd->d")

    _T = np.array([[2.0, 1.0], [1.0, 3.0]])
    if not (
        np.allclose(_fast_eigvalsh(_T), np.linalg.eigvalsh(_T))
        and np.allclose(_fast_solve(_T, np.ones(2)), np.linalg.solve(_T, np.ones(2)))
    ):
        raise ImportError("numpy's private LAPACK gufuncs differ")
    FAST_LINALG = True
except (ImportError, AttributeError, TypeError):  # a numpy without these private gufuncs
    _fast_eigvalsh, _fast_solve = _public_eigvalsh, _public_solve
    FAST_LINALG = False


def skew(v):
    """Reference form. Cross-product matrix ``[v]x`` (paper, the equation after ``Gamma f = xi``):
    ``skew(v) @ u == np.cross(v, u)``."""
    v0, v1, v2 = np.asarray(v, dtype=float).tolist()
    return np.array(((0.0, -v2, v1), (v2, 0.0, -v0), (-v1, v0, 0.0)))


def _cross(a, b):
    """a x b for 3-sequences of Python floats (tuple); ~20x faster than np.cross."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return (a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0)


def _floats3(v):
    """A 3-vector as a tuple of Python floats (tuples of floats pass through)."""
    if type(v) is tuple:
        return v
    return tuple(np.asarray(v, dtype=float).tolist())


def x_rcm(x_ee, x_ins, eta):
    """Reference form. RCM point on the shaft, eq. (1) ``eq:def_RCM``:
    ``x_rcm = x_ee + eta (x_ins - x_ee)``, eta in (0, 1)."""
    x_ee = np.asarray(x_ee, dtype=float)
    x_ins = np.asarray(x_ins, dtype=float)
    return x_ee + float(eta) * (x_ins - x_ee)


def rcm_jacobian(Jv_ee, Jv_ins, d_ins, eta):
    """Reference form. RCM Jacobian, eq. (4) ``RCM_jacob`` (from eq. (2) ``RCM_velocity``):
    ``J_rcm = [Jv_ee + eta (Jv_ins - Jv_ee) | d_ins]``, 3 x (n + 1), so that
    ``xdot_rcm = J_rcm [qdot; etadot]``.

    ``Jv_ee`` and ``Jv_ins`` are the 3 x n translational Jacobians of the points x_ee
    and x_ins (world frame), ``d_ins = x_ins - x_ee``.
    """
    Jv_ee = np.asarray(Jv_ee, dtype=float)
    eta = float(eta)
    n = Jv_ee.shape[1]
    J = np.empty((3, n + 1))
    J[:, :n] = Jv_ee + eta * (np.asarray(Jv_ins, dtype=float) - Jv_ee)
    J[:, n] = d_ins
    return J


def total_jacobian(Jv_ins, J_rcm):
    """Reference form. Augmented Jacobian, eq. (9) ``eq:total_jacobian``:
    ``J_total = [[Jv_ins, 0_{3x1}], [J_rcm]]``, 6 x (n + 1); rows are
    ``[xdot_ins; xdot_rcm]``."""
    Jv_ins = np.asarray(Jv_ins, dtype=float)
    n = Jv_ins.shape[1]
    J = np.empty((6, n + 1))
    J[:3, :n] = Jv_ins
    J[:3, n] = 0.0
    J[3:] = J_rcm
    return J


def omega(d_ins):
    """Reference form. Axial projector, eq. ``eqn:Omega_proj``: ``Omega = n n^T``, ``n = d_ins/|d_ins|``.
    ``I - Omega`` projects onto the plane perpendicular to the shaft."""
    d = np.asarray(d_ins, dtype=float)
    n = d / np.linalg.norm(d)
    return np.outer(n, n)


def admittance_velocity(f_rcm_hat, f_desired, d_ins, K_adm):
    """Admittance law, eq. ``RCM_velocity2`` with ``force_error`` and ``Omega_proj``:
    ``xdot_cmd,rcm = K_adm (I - n n^T) (f_rcm_hat - f_rcm_desired)``.

    The RCM point is commanded to move (in the plane perpendicular to the shaft) in the
    direction of the force the body exerts on the shaft, i.e. it yields to the body.
    """
    d0, d1, d2 = _floats3(d_ins)
    f0, f1, f2 = _floats3(f_rcm_hat)
    g0, g1, g2 = _floats3(f_desired)
    e0, e1, e2 = f0 - g0, f1 - g1, f2 - g2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    c = (d0 * e0 + d1 * e1 + d2 * e2) / dd if dd > 0.0 else math.nan
    K = float(K_adm)
    return np.array((K * (e0 - c * d0), K * (e1 - c * d1), K * (e2 - c * d2)))


def rcm_velocity_on_shaft(v_rcm, d_law, d_ik):
    """Not in the paper: the law's RCM velocity ``v_rcm`` (a tuple of 3 floats, world
    frame), given relative to the shaft axis ``d_law`` it was computed on (the measured
    shaft, x_ins - x_ee), re-expressed on the IK's own shaft ``d_ik`` (at its command):
    with m = d_law/|d_law|, n = d_ik/|d_ik|, a = m . v and u = v - a m (the part across
    m), ``(I - n n^T) u + a n``: the part across the measured shaft stays across the
    commanded one, the part along it (zero for the admittance law) goes along it.

    Why: the commanded shaft leads the measured one by the servo's lag (and by more
    while the estimator's inputs are held over lost messages), so a velocity across the
    measured shaft has a small part along the commanded one; the IK integrates it into
    eta, which then walks along the shaft away from the port (docs/lcm.md, "The RCM
    along the shaft"). Returns ``v_rcm`` unchanged when either axis is zero or
    non-finite."""
    v0, v1, v2 = v_rcm
    a0, a1, a2 = d_law
    b0, b1, b2 = d_ik
    aa = a0 * a0 + a1 * a1 + a2 * a2
    bb = b0 * b0 + b1 * b1 + b2 * b2
    if not (aa > 0.0 and bb > 0.0 and math.isfinite(aa) and math.isfinite(bb)):
        return v_rcm
    na = math.sqrt(aa)
    m0, m1, m2 = a0 / na, a1 / na, a2 / na
    a = m0 * v0 + m1 * v1 + m2 * v2
    u0, u1, u2 = v0 - a * m0, v1 - a * m1, v2 - a * m2
    nb = math.sqrt(bb)
    n0, n1, n2 = b0 / nb, b1 / nb, b2 / nb
    c = n0 * u0 + n1 * u1 + n2 * u2 - a
    return (u0 - c * n0, u1 - c * n1, u2 - c * n2)


def gamma_hat(m_b, f_b, d_ins, min_lateral_force):
    """Case criterion, eq. ``gama_criterion`` (with ``eq:18``..``eqn:criterion_gamma``):
    ``gamma_hat = |m_b| / |d_ins x f_b|``.

    For a single force ``f`` at ``r' = gamma d_ins`` (``f_b = -f``,
    ``m_b = -r' x f = gamma d_ins x f_b``) this returns ``gamma`` exactly.
    ``m_b`` is the moment about ``x_ee``.

    Returns ``(gamma_hat, lateral_force)`` with ``lateral_force = |d_ins x f_b| / |d_ins|``
    (N), the part of ``f_b`` perpendicular to the shaft. The ratio carries no
    information when the lateral force is small: then the denominator is floored at
    ``|d_ins| * min_lateral_force`` (so the value stays finite) and the caller must
    look at ``lateral_force`` (``< min_lateral_force``) to know it is not informative.
    ``min_lateral_force`` should be > 0.
    """
    m0, m1, m2 = _floats3(m_b)
    d = _floats3(d_ins)
    c0, c1, c2 = _cross(d, _floats3(f_b))
    d_norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    cross_norm = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    lateral_force = cross_norm / d_norm if d_norm > 0.0 else math.nan
    denom = max(cross_norm, d_norm * float(min_lateral_force), _TINY)
    return math.sqrt(m0 * m0 + m1 * m1 + m2 * m2) / denom, lateral_force


_TINY = float(np.finfo(float).tiny)


def case1_estimate(f_b):
    """Reference form. Case 1 estimator (single force at the RCM), paper section "Single Force Loading":
    ``f_rcm_hat = -f_b`` (from ``f_b + f_rcm = 0``)."""
    return -np.asarray(f_b, dtype=float)


def gamma_matrix(d_ins, eta):
    """Reference form. Force estimation matrix Gamma (paper, case 2, ``Gamma f_case2 = xi_b``), 6 x 6:
    ``[[I, I], [[d]x, eta [d]x]]`` acting on ``f_case2 = [f_ins; f_rcm]``; it stacks
    eq. ``eqn:force_equilibrium`` and ``eqn:moment_equilibrium`` with
    ``r = eta d_ins`` (``eqn:r_t_definition``). Rank 5 for ``d != 0``, ``eta != 1``:
    its null space is ``span{[n; -n]}`` (an axial force pair that cancels)."""
    S = skew(d_ins)
    eye = np.eye(3)
    return np.block([[eye, eye], [S, float(eta) * S]])


def case2_prior(f_b):
    """Reference form. The trusted prior ``f_case2^(t0) = [f_ins; f_rcm]`` this project uses.

    The port's seal lets the shaft slide, so the trocar carries no axial load: all
    the external force is put at the tip, ``prior = [-f_b; 0]``. Only the prior's
    null-space (axial) component matters, so case 2 then gives ``f_rcm . n = 0`` and
    ``f_ins . n = -f_b . n`` (the whole axial load at the tip). Since the admittance
    law (eq. ``RCM_velocity2``) projects out the axial part of ``f_rcm``, this choice
    does not move the robot; it only makes the reported split physical.
    """
    f0, f1, f2 = _floats3(f_b)
    return np.array((-f0, -f1, -f2, 0.0, 0.0, 0.0))


def case2_estimate_pinv(f_b, m_b, d_ins, eta, prior):
    """Reference form. Case 2 estimator, the paper's formula LITERALLY (section "Two Forces Loading"):
    ``f_case2_hat = Gamma^+ xi_b + (I - Gamma^+ Gamma) rho``, ``xi_b = [-f_b; -m_b]``,
    with ``np.linalg.pinv`` (SVD). Returns ``(f_ins_hat, f_rcm_hat)``.

    The paper defines rho as the gradient of ``1/2 |f - f^(t0)|^2`` evaluated at the
    estimate itself, which is implicit. We take ``rho = prior = f_case2^(t0)``: the
    exact minimiser of ``|f - prior|^2`` subject to ``Gamma f = xi`` (in the
    least-squares sense when ``xi`` is not in the range of Gamma, e.g. a torsion
    ``m_b . n != 0``) is ``Gamma^+ xi + (I - Gamma^+ Gamma) prior``.
    """
    G = gamma_matrix(d_ins, eta)
    xi = -np.concatenate([np.asarray(f_b, dtype=float), np.asarray(m_b, dtype=float)])
    Gp = np.linalg.pinv(G)
    f = Gp @ xi + (np.eye(6) - Gp @ G) @ np.asarray(prior, dtype=float)
    return f[:3], f[3:]


def case2_estimate(f_b, m_b, d_ins, eta, prior):
    """Reference form. Case 2 estimator in closed form (no SVD); same result as
    :func:`case2_estimate_pinv` (``Gamma^+ xi + (I - Gamma^+ Gamma) prior``).

    Derivation. Let ``s = f_ins + f_rcm`` and ``t = f_ins + eta f_rcm`` (invertible
    for eta != 1). The equations are ``s = -f_b`` (``eqn:force_equilibrium``) and
    ``d x t = -m_b`` (``eqn:moment_equilibrium``, moment about x_ee). The latter fixes
    only the part of t perpendicular to d: ``t_perp = (d x m_b) / |d|^2`` (check:
    ``d x t_perp = n (n . m_b) - m_b = -m_b_perp``); an axial moment ``m_b . n`` cannot
    be produced by forces on the axis and is dropped (the least-squares residual, as
    the pseudo-inverse does). Hence the lateral parts

        f_rcm_perp = (s_perp - t_perp) / (1 - eta)
        f_ins_perp = (t_perp - eta s_perp) / (1 - eta)

    The axial parts satisfy only ``a_ins + a_rcm = s . n``: the solution set is a line
    along the null space ``span{[n; -n]}`` of Gamma; the point of it nearest to the
    prior ``[p_ins; p_rcm]`` has ``a_ins = (s . n + p_ins . n - p_rcm . n) / 2``.
    Returns ``(f_ins_hat, f_rcm_hat)``.
    """
    p = prior if type(prior) is tuple else tuple(np.asarray(prior, dtype=float).tolist())
    f_ins, f_rcm = case2_estimate_floats(_floats3(f_b), _floats3(m_b), _floats3(d_ins), float(eta), p)
    return np.array(f_ins), np.array(f_rcm)


def case2_estimate_floats(f_b, m_b, d_ins, eta, prior):
    """:func:`case2_estimate` on tuples of Python floats (``prior`` a 6-tuple);
    returns ``(f_ins, f_rcm)`` as tuples, NaN when degenerate (d = 0 or eta = 1).
    The fast path the estimator block uses."""
    d = d_ins
    fb0, fb1, fb2 = f_b
    p = prior
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    if not (dd > 0.0 and eta != 1.0):  # degenerate: like numpy, non-finite result
        nan = math.nan
        return (nan, nan, nan), (nan, nan, nan)
    dn = math.sqrt(dd)
    n0, n1, n2 = d[0] / dn, d[1] / dn, d[2] / dn
    s0, s1, s2 = -fb0, -fb1, -fb2  # s = f_ins + f_rcm
    s_ax = s0 * n0 + s1 * n1 + s2 * n2
    sp0, sp1, sp2 = s0 - s_ax * n0, s1 - s_ax * n1, s2 - s_ax * n2
    t0, t1, t2 = _cross(d, m_b)  # t_perp = d x m_b / |d|^2
    t0, t1, t2 = t0 / dd, t1 / dd, t2 / dd
    inv = 1.0 / (1.0 - eta)
    a_ins = 0.5 * (s_ax + (p[0] * n0 + p[1] * n1 + p[2] * n2) - (p[3] * n0 + p[4] * n1 + p[5] * n2))
    a_rcm = s_ax - a_ins
    f_rcm = ((sp0 - t0) * inv + a_rcm * n0, (sp1 - t1) * inv + a_rcm * n1, (sp2 - t2) * inv + a_rcm * n2)
    f_ins = (
        (t0 - eta * sp0) * inv + a_ins * n0,
        (t1 - eta * sp1) * inv + a_ins * n1,
        (t2 - eta * sp2) * inv + a_ins * n2,
    )
    return f_ins, f_rcm


def redundancy_resolution(J_total, x_dot_cmd, w, damping_threshold, max_damping):
    """Reference form. Redundancy resolution, eq. (16) ``eq:16`` / ``redundancy_without_admt``:
    ``[qdot; etadot] = J^+ xdot_cmd + (I - J^+ J) w``.

    ``J^+ = J^T (J J^T + lambda^2 I)^-1`` (damped least squares, Nakamura/Maciejewski):
    ``lambda^2 = 0`` while the smallest singular value ``sigma_min`` of J (square root
    of the smallest eigenvalue of the 6 x 6 ``J J^T``) is at or above
    ``damping_threshold``, else ``lambda^2 = (1 - (sigma_min/threshold)^2) max_damping^2``.
    Computed as ``w + J^T (J J^T + lambda^2 I)^-1 (xdot_cmd - J w)`` with one 6 x 6
    linear solve (no SVD). With ``lambda = 0`` the task ``J x = xdot_cmd`` holds exactly
    and the w term lies in the null space of J.

    Returns ``(x, sigma_min)`` with ``x = [qdot; etadot]``.
    """
    J = np.asarray(J_total, dtype=float)
    xd = np.asarray(x_dot_cmd, dtype=float)
    w = np.asarray(w, dtype=float)
    A, sigma_min, lam2 = _damped_gram(J, damping_threshold, max_damping)
    rhs = xd - J @ w
    if lam2 > 0.0 or sigma_min > 0.0:  # A positive definite
        y = _fast_solve(A, rhs)
    else:
        # Exactly singular and no damping requested: least-squares fallback.
        y = np.linalg.lstsq(A, rhs, rcond=None)[0]
    return w + J.T @ y, sigma_min


def _damped_gram(J, damping_threshold, max_damping):
    """``(J J^T + lambda^2 I, sigma_min, lambda^2)`` of the damped least squares
    of :func:`redundancy_resolution`."""
    A = J.dot(J.T)  # = J @ J.T (ndarray.dot: less call overhead than @)
    ev_min = float(_fast_eigvalsh(A)[0])
    sigma_min = math.sqrt(ev_min) if ev_min > 0.0 else 0.0
    thr = float(damping_threshold)
    if sigma_min >= thr:
        lam2 = 0.0
    else:
        lam2 = (1.0 - (sigma_min / thr) ** 2) * float(max_damping) ** 2
        A.flat[:: A.shape[0] + 1] += lam2
    return A, sigma_min, lam2


def null_space_vector(eta, eta0, gain, n_joints=7):
    """Reference form. Null-space vector for eq. (16), from the cost ``L = 1/2 (eta - eta0)^2`` (``weight``):
    ``w = -gain * (eta - eta0) e_{n+1}`` (descent of L).

    NOTE: the paper's eq. (24) writes ``w = +grad L``, which added through
    ``(I - J^+ J)`` drives eta AWAY from eta0; we use descent, ``w = -gain grad L``.
    (With a rigid shaft and the full 3-row RCM task, ``e_{n+1}`` lies in the row space
    of J_total, so the exact projector annihilates this w: eta is then fixed by the
    task and this term only acts through the damping of J^+ near singularities.)
    """
    w = np.zeros(n_joints + 1)
    w[n_joints] = -float(gain) * (float(eta) - float(eta0))
    return w


def redundancy_resolution_eta(J_total, x_dot_cmd, w_eta, damping_threshold, max_damping):
    """:func:`redundancy_resolution` with the null-space vector along the eta column
    only, ``w = w_eta e_{n+1}`` (the form :func:`null_space_vector` returns), on
    Python floats: ``x_dot_cmd`` a sequence of 6 floats, ``w_eta`` a float.

    ``J w = w_eta J[:, n]`` needs no product, and ``w + J^T y`` adds ``w_eta`` to
    the last entry only, so this is the same computation with three numpy calls
    fewer. Returns ``(x, sigma_min)`` with ``x = [qdot; etadot]`` a list of floats.
    """
    J = J_total
    A, sigma_min, lam2 = _damped_gram(J, damping_threshold, max_damping)
    n = J.shape[1] - 1
    c0, c1, c2, c3, c4, c5 = J[:, n].tolist()
    x0, x1, x2, x3, x4, x5 = x_dot_cmd
    w = float(w_eta)
    rhs = np.array((x0 - c0 * w, x1 - c1 * w, x2 - c2 * w, x3 - c3 * w, x4 - c4 * w, x5 - c5 * w))
    if lam2 > 0.0 or sigma_min > 0.0:  # A positive definite
        y = _fast_solve(A, rhs)
    else:
        y = np.linalg.lstsq(A, rhs, rcond=None)[0]
    x = y.dot(J).tolist()  # = J.T @ y
    x[n] += w
    return x, sigma_min
