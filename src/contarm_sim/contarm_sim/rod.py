"""Compiled kernels (numba) of the Cosserat-rod statics with parallel tendons.

Model (Rucker & Webster, IEEE T-RO 27(6), 2011, specialised to tendons that run
parallel to the backbone through spacers, frictionless):

    p' = R v,   R' = R [u]x                      (kinematics, body-frame strains)
    m_b = K_bt u,  n_b = K_se (v - e3)           (linear elastic backbone, body frame)

We integrate the internal force N and moment M of the *combined* body, backbone
plus the tendon segments distal to the cut at s. Tendon tensions are then
internal, and only external loads change N and M:

    N' = -f_ext,   M' = -p' x N                   (f_ext: weight rho A g; point masses jump N)

so for dead loads (gravity, a tip force fixed in contarm_base) N(s) is known in
closed form, and only the base moment M(0) is unknown. At a cut, each tendon i
passing it carries tau_i along its tangent t_i = R a_i/|a_i| with
a_i = v + u x r_i (r_i: its constant routing point in the body frame), so

    R^T M = K_bt u + sum_i tau_i r_i x a_i/|a_i|
    R^T N = K_se (v - e3) + sum_i tau_i a_i/|a_i|

which we solve for (u, v) by Newton at every evaluation (warm from the previous
one; 1-2 iterations). In the inextensible, unshearable limit v = e3 and only
the first equation is solved. Orientation is a unit quaternion; RK4 on
[p, q, M, tendon lengths, integral of p].
"""
from __future__ import annotations

import numpy as np
from numba import njit

# Newton on (u, v) stops after a step below STRAIN_TOL (1 + |x|): convergence is
# quadratic, so the error left after that step is of order STRAIN_TOL^2.
STRAIN_TOL = 1e-7
STRAIN_MAXIT = 30


@njit(cache=True, fastmath=False)
def quat_to_matrix(q, R):
    """R from the (not necessarily unit) quaternion q = (w, x, y, z), in place; False for q = 0 (no rotation:
    a failed trial step's state, which the callers reject rather than divide by zero in compiled code)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = w * w + x * x + y * y + z * z
    if not n > 0.0:
        return False
    s = 2.0 / n
    R[0, 0] = 1.0 - s * (y * y + z * z)
    R[0, 1] = s * (x * y - z * w)
    R[0, 2] = s * (x * z + y * w)
    R[1, 0] = s * (x * y + z * w)
    R[1, 1] = 1.0 - s * (x * x + z * z)
    R[1, 2] = s * (y * z - x * w)
    R[2, 0] = s * (x * z - y * w)
    R[2, 1] = s * (y * z + x * w)
    R[2, 2] = 1.0 - s * (x * x + y * y)
    return True


@njit(cache=True)
def _solve_linear(A, b, n):
    """Gaussian elimination with partial pivoting, in place; the solution ends in b."""
    for k in range(n):
        piv = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                piv = i
        if big == 0.0:
            return False
        if piv != k:
            for j in range(n):
                A[k, j], A[piv, j] = A[piv, j], A[k, j]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, n):
            f = A[i, k] / A[k, k]
            if f != 0.0:
                for j in range(k, n):
                    A[i, j] -= f * A[k, j]
                b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        acc = b[k]
        for j in range(k + 1, n):
            acc -= A[k, j] * b[j]
        b[k] = acc / A[k, k]
    return True


@njit(cache=True)
def solve_strains(mb, nb, rs, taus, active, kbt, kse, inextensible, x, J, g, alen, P, A):
    """Solve the constitutive balance above for x = (u, v) in place.

    mb, nb: R^T M and R^T N. Leaves |a_i| of every active tendon in alen.
    J, g, P, A: scratch space (6x6, 6, 3x3, 3x3), so that nothing is allocated here.
    Returns the Newton iterations used, or -1 if it did not converge.
    """
    n = 3 if inextensible else 6
    if inextensible:
        x[3] = 0.0
        x[4] = 0.0
        x[5] = 1.0
    for it in range(1, STRAIN_MAXIT + 1):
        for i in range(6):
            g[i] = 0.0
            for j in range(6):
                J[i, j] = 0.0
        for i in range(3):
            g[i] = kbt[i] * x[i] - mb[i]
            J[i, i] = kbt[i]
            if not inextensible:
                e = 1.0 if i == 2 else 0.0
                g[3 + i] = kse[i] * (x[3 + i] - e) - nb[i]
                J[3 + i, 3 + i] = kse[i]
        u0, u1, u2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
        for k in range(rs.shape[0]):
            if not active[k]:
                continue
            tau = taus[k]
            r0, r1, r2 = rs[k, 0], rs[k, 1], rs[k, 2]
            # a = v + u x r
            a0 = v0 + u1 * r2 - u2 * r1
            a1 = v1 + u2 * r0 - u0 * r2
            a2 = v2 + u0 * r1 - u1 * r0
            na = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            alen[k] = na
            if not na > 0.0:     # the tendon's tangent undefined (a trial strain folds it onto itself): fail
                return -1
            t0, t1, t2 = a0 / na, a1 / na, a2 / na
            if tau == 0.0:
                continue
            # moment r x t, force t
            g[0] += tau * (r1 * t2 - r2 * t1)
            g[1] += tau * (r2 * t0 - r0 * t2)
            g[2] += tau * (r0 * t1 - r1 * t0)
            if not inextensible:
                g[3] += tau * t0
                g[4] += tau * t1
                g[5] += tau * t2
            # P = (I - t t^T)/|a| = dt/da;  da/du = -[r]x ;  da/dv = I
            tt = (t0, t1, t2)
            rr = (r0, r1, r2)
            for i in range(3):
                for j in range(3):
                    P[i, j] = ((1.0 if i == j else 0.0) - tt[i] * tt[j]) / na
            # A = P @ (-[r]x): column j of -[r]x is -(r x e_j) = e_j x r
            for j in range(3):
                c0 = rr[2] * (1.0 if j == 1 else 0.0) - rr[1] * (1.0 if j == 2 else 0.0)
                c1 = rr[0] * (1.0 if j == 2 else 0.0) - rr[2] * (1.0 if j == 0 else 0.0)
                c2 = rr[1] * (1.0 if j == 0 else 0.0) - rr[0] * (1.0 if j == 1 else 0.0)
                for i in range(3):
                    A[i, j] = P[i, 0] * c0 + P[i, 1] * c1 + P[i, 2] * c2
            # d(r x t) = [r]x dt
            for j in range(3):
                J[0, j] += tau * (r1 * A[2, j] - r2 * A[1, j])
                J[1, j] += tau * (r2 * A[0, j] - r0 * A[2, j])
                J[2, j] += tau * (r0 * A[1, j] - r1 * A[0, j])
                if not inextensible:
                    J[0, 3 + j] += tau * (r1 * P[2, j] - r2 * P[1, j])
                    J[1, 3 + j] += tau * (r2 * P[0, j] - r0 * P[2, j])
                    J[2, 3 + j] += tau * (r0 * P[1, j] - r1 * P[0, j])
                    for i in range(3):
                        J[3 + i, j] += tau * A[i, j]
                        J[3 + i, 3 + j] += tau * P[i, j]
        for i in range(n):
            g[i] = -g[i]
        if not _solve_linear(J, g, n):
            return -1
        step = 0.0
        size = 0.0
        for i in range(n):
            x[i] += g[i]
            step += g[i] * g[i]
            size += x[i] * x[i]
        if step <= (STRAIN_TOL * STRAIN_TOL) * (1.0 + size):
            return it
    return -1


@njit(cache=True)
def _derivative(s, y, dy, seg_start, N0, qg, rs, taus, active, kbt, kse, inextensible,
                x, J, g, alen, R, nt, scratch, P, A):
    """dy/ds for y = [p(3), q(4), M(3), lengths(nt), int p(3)]. Returns False on failure."""
    if not quat_to_matrix(y[3:7], R):
        return False
    ds = s - seg_start
    N = scratch[0]
    mb = scratch[1]
    nb = scratch[2]
    for i in range(3):
        N[i] = N0[i] - qg[i] * ds
    for i in range(3):
        mb[i] = R[0, i] * y[7] + R[1, i] * y[8] + R[2, i] * y[9]
        nb[i] = R[0, i] * N[0] + R[1, i] * N[1] + R[2, i] * N[2]
    if solve_strains(mb, nb, rs, taus, active, kbt, kse, inextensible, x, J, g, alen, P, A) < 0:
        return False
    u0, u1, u2 = x[0], x[1], x[2]
    v0, v1, v2 = x[3], x[4], x[5]
    # p' = R v
    for i in range(3):
        dy[i] = R[i, 0] * v0 + R[i, 1] * v1 + R[i, 2] * v2
    # q' = 1/2 q (x) (0, u)
    w, qx, qy, qz = y[3], y[4], y[5], y[6]
    dy[3] = 0.5 * (-qx * u0 - qy * u1 - qz * u2)
    dy[4] = 0.5 * (w * u0 + qy * u2 - qz * u1)
    dy[5] = 0.5 * (w * u1 + qz * u0 - qx * u2)
    dy[6] = 0.5 * (w * u2 + qx * u1 - qy * u0)
    # M' = -p' x N
    dy[7] = -(dy[1] * N[2] - dy[2] * N[1])
    dy[8] = -(dy[2] * N[0] - dy[0] * N[2])
    dy[9] = -(dy[0] * N[1] - dy[1] * N[0])
    for k in range(nt):
        dy[10 + k] = alen[k] if active[k] else 0.0
    for i in range(3):
        dy[10 + nt + i] = y[i]
    return True


@njit(cache=True)
def integrate(M0, p0, q0, seg_s, seg_N0, seg_steps, qg, rs, taus, ends, kbt, kse, inextensible,
              x0, record, out_s, out_y, out_x):
    """Integrate base to tip from base moment M0.

    seg_s: segment boundaries (spacers, section ends, tip); seg_N0[k]: combined N at
    s = seg_s[k]+; seg_steps[k]: RK4 steps in segment k. x0: (u, v) guess at the
    base, updated to the base strains. If `record`, node values go to out_* (one
    row per step boundary, base included).
    Returns (status, y_tip) with status 0 on success, k+1 if the strain solve
    failed in segment k.
    """
    nt = rs.shape[0]
    ny = 13 + nt
    y = np.zeros(ny)
    y[0:3] = p0
    y[3:7] = q0
    y[7:10] = M0
    x = x0.copy()
    J = np.empty((6, 6))
    g = np.empty(6)
    alen = np.ones(nt)
    R = np.empty((3, 3))
    P = np.empty((3, 3))
    A = np.empty((3, 3))
    scratch = np.empty((3, 3))
    k1 = np.empty(ny)
    k2 = np.empty(ny)
    k3 = np.empty(ny)
    k4 = np.empty(ny)
    yt = np.empty(ny)
    active = np.zeros(nt, dtype=np.bool_)
    node = 0
    nseg = seg_s.shape[0] - 1
    for seg in range(nseg):
        a, b = seg_s[seg], seg_s[seg + 1]
        for k in range(nt):
            active[k] = ends[k] >= b - 1e-12
        steps = seg_steps[seg]
        h = (b - a) / steps
        N0 = seg_N0[seg]
        for step in range(steps):
            s = a + step * h
            if not _derivative(s, y, k1, a, N0, qg, rs, taus, active, kbt, kse, inextensible,
                               x, J, g, alen, R, nt, scratch, P, A):
                return seg + 1, y
            if seg == 0 and step == 0:
                x0[:] = x
            if record:
                out_s[node] = s
                out_y[node, :] = y
                out_x[node, :] = x
                node += 1
            for i in range(ny):
                yt[i] = y[i] + 0.5 * h * k1[i]
            if not _derivative(s + 0.5 * h, yt, k2, a, N0, qg, rs, taus, active, kbt, kse,
                               inextensible, x, J, g, alen, R, nt, scratch, P, A):
                return seg + 1, y
            for i in range(ny):
                yt[i] = y[i] + 0.5 * h * k2[i]
            if not _derivative(s + 0.5 * h, yt, k3, a, N0, qg, rs, taus, active, kbt, kse,
                               inextensible, x, J, g, alen, R, nt, scratch, P, A):
                return seg + 1, y
            for i in range(ny):
                yt[i] = y[i] + h * k3[i]
            if not _derivative(s + h, yt, k4, a, N0, qg, rs, taus, active, kbt, kse,
                               inextensible, x, J, g, alen, R, nt, scratch, P, A):
                return seg + 1, y
            for i in range(ny):
                y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            qn = np.sqrt(y[3] ** 2 + y[4] ** 2 + y[5] ** 2 + y[6] ** 2)
            for i in range(3, 7):
                y[i] /= qn
    if record:
        # tip node: strains from the tip state (tendons ending at the tip still count at s = L-)
        dummy = np.empty(ny)
        _derivative(seg_s[nseg], y, dummy, seg_s[nseg - 1], seg_N0[nseg - 1], qg, rs, taus, active,
                    kbt, kse, inextensible, x, J, g, alen, R, nt, scratch, P, A)
        out_s[node] = seg_s[nseg]
        out_y[node, :] = y
        out_x[node, :] = x
    return 0, y
