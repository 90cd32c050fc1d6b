"""Cosserat-rod dynamics of the arm: implicit in time, shooting in space (Till, Aloi & Rucker,
"Real-time dynamics of soft and continuum robots based on Cosserat rod models", IJRR 38(6), 2019).

The rod is the statics' combined body (backbone plus the tendon segments distal to a cut, rod.py),
with what the statics leave out added as loads on it:

    N' = rho A (p_tt - g) + c_d |p_t| p_t            (translational inertia, weight, quadratic air drag)
    M' = -p' x N + R (rho J w_t + w x rho J w)        (rotary inertia; w: body angular velocity)
    w' = u_t - u x w                                  (compatibility of angular velocity and curvature)
    R^T M = K_bt u + B_bt u_t + tendon moments,  R^T N = K_se (v - e3) + B_se v_t + tendon forces

(Kelvin-Voigt damping B_bt, B_se). Spacers and the tip mass are point masses: N jumps by
m (p_tt - g) across one. Time derivatives are BDF-alpha (Till et al., Sec. 3.2):

    y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1),
    c0 = (1.5 + a) / (dt (1 + a)), c1 = -2 / dt, c2 = (0.5 + a) / (dt (1 + a)), d1 = a / (1 + a)

for alpha a in [-0.5, 0] (-0.5: the trapezoidal rule, no numerical damping; 0: BDF2). The part
of y_t known from earlier steps, y_h = c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1), is kept at every
point where the spatial RK4 evaluates the right-hand side (4 per step: each evaluation point
has its own time history), for p, p_t, u, v and w. Each time step is then a boundary-value
problem in s: the base force and moment N(0), M(0) are shot so that the tip's free-end
conditions N(L) = F_tip + m_tip (g - p_tt), M(L) = L_tip hold (Newton on N(0), M(0) and the
inner junctions' states, Broyden updates of the inverse of a finite-difference Jacobian kept
from step to step, warm from the last step; the converged pass is the step's record). A step
converges or raises ConvergenceError; the state is then left at the last converged step.

Spatial convergence: the time histories live on the nodes; RK4's midpoint stages interpolate
them (cubic) within the stretch of rod between tendon ends, and where tendons end (the strains
jump) the node is kept twice, its values from each side (`_midpoint_stencils`). Measured on
roboarm.yaml, a section-1 tendon's step, tip against 3.75 mm steps: 0.039 / 0.0066 / 0.0011 mm at
30 / 15 / 7.5 mm (an interpolation across the tendon end made it 2.5 / 1.2 / 0.36 mm: first order).

With c0 = 0 and no history the same equations are the statics: `DynamicRod.rest` starts from
that equilibrium (p_t = 0 everywhere).

Contact (`DynamicRod.obstacle`, a rigid sphere): the tip sticks where its path met the surface,
as in the statics' StickingContact. While pinned, the tip's free-end force condition gains the
obstacle's force f as three more unknowns and p(L) = pin as three more conditions; the pin holds
until f would pull and the free step stays outside (see `step`).

Tendon-spacer friction (the arm file's sections[].friction, mu): a tendon sliding over the
spacers loses tension by the capstan law, tau(s) = tau(0) exp(-sigma mu theta(s)), theta(s) the
turning of its tangent from the base (here int |u_perp| ds, exact for a planar bend), sigma the
sign of its sliding (+1 pulled in: the tension falls toward its end; -1 let out: it grows),
smoothed as tanh(v / v_s) with v the rate its path shortens at, from the last step. The friction
between tendon and spacer is internal to the combined body, so only the tendon tension in the
constitutive balance changes. A sticking tendon (|v| << v_s) sees no friction at all, so the
stick phase's tension is not held between the capstan bounds: hysteresis comes from the sliding.
Near a reversal (|v| ~ v_s = 1e-4 m/s) the friction's sign hangs on the path length's rate, which
the spatial step changes by that much: over 3 s of the identification excitation (roboarm.yaml,
mu 0.1) the tip differs from 3.75 mm steps by 0.34 / 0.25 / 0.15 mm at 30 / 15 / 7.5 mm (without
friction 0.05 / 0.009 / 0.002 mm; with v_s = 1e-3 m/s 0.22 / 0.08 / 0.02 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from contarm_common.arm import ArmConfig
from numba import njit

from contarm_sim import rod
from contarm_sim.contact import SphereObstacle
from contarm_sim.solver import ConvergenceError, Loads, StaticSolver, quaternion_from_matrix

NY = 16          # p(3), q(4), N(3), M(3), w(3)
DEFAULT_STEP = 0.03   # [m] the largest spatial step by default (DynamicRod)
NREC = 27        # per evaluation point: p, p_t, p_tt, u, u_t, v, v_t, w, w_t


@njit(cache=True)
def _rhs(y, dy, slot, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff, bbt, bse,
         inextensible, x, J, g, alen, R, P, A, mb, nb, record, out, nf, sigma, mu, tau_local):
    """dy/ds at evaluation point `slot`; hist[slot] = (p_h, pt_h, u_h, v_h, w_h). False on failure.

    With friction (nf = number of tendons, else 0) y[16 + i] is tendon i's capstan exponent
    E_i(s) = int mu |u_perp| ds (mu |u_perp|: how fast its tangent turns), and the tension at s is
    tau_i(0) exp(-sigma_i E_i(s)), sigma_i the smoothed sign of its sliding (+1: pulled in)."""
    if not rod.quat_to_matrix(y[3:7], R):
        return False
    for k in range(rs.shape[0]):
        tau_local[k] = taus[k] * math.exp(-sigma[k] * y[16 + k]) if nf > 0 else taus[k]
    for i in range(3):
        mb[i] = R[0, i] * y[10] + R[1, i] * y[11] + R[2, i] * y[12] - bbt[i] * hist[slot, 6 + i]
        nb[i] = R[0, i] * y[7] + R[1, i] * y[8] + R[2, i] * y[9] - bse[i] * hist[slot, 9 + i]
    nb[2] -= c0 * bse[2]   # K_se (v - e3) + B_se (c0 v + v_h) = (K_se + c0 B_se)(v - e3) + c0 B_se e3 + B_se v_h
    if rod.solve_strains(mb, nb, rs, tau_local, active, kbt_eff, kse_eff, inextensible, x, J, g, alen, P, A) < 0:
        return False
    u0, u1, u2 = x[0], x[1], x[2]
    for k in range(nf):
        dy[16 + k] = mu * math.sqrt(u0 * u0 + u1 * u1) if active[k] else 0.0
    for i in range(3):
        dy[i] = R[i, 0] * x[3] + R[i, 1] * x[4] + R[i, 2] * x[5]
    qw, qx, qy, qz = y[3], y[4], y[5], y[6]
    dy[3] = 0.5 * (-qx * u0 - qy * u1 - qz * u2)
    dy[4] = 0.5 * (qw * u0 + qy * u2 - qz * u1)
    dy[5] = 0.5 * (qw * u1 + qz * u0 - qx * u2)
    dy[6] = 0.5 * (qw * u2 + qx * u1 - qy * u0)
    pt0 = c0 * y[0] + hist[slot, 0]
    pt1 = c0 * y[1] + hist[slot, 1]
    pt2 = c0 * y[2] + hist[slot, 2]
    a0 = c0 * pt0 + hist[slot, 3]
    a1 = c0 * pt1 + hist[slot, 4]
    a2 = c0 * pt2 + hist[slot, 5]
    speed = math.sqrt(pt0 * pt0 + pt1 * pt1 + pt2 * pt2)
    dy[7] = rho_a * (a0 - g_vec[0]) + drag * speed * pt0
    dy[8] = rho_a * (a1 - g_vec[1]) + drag * speed * pt1
    dy[9] = rho_a * (a2 - g_vec[2]) + drag * speed * pt2
    ut0 = c0 * u0 + hist[slot, 6]
    ut1 = c0 * u1 + hist[slot, 7]
    ut2 = c0 * u2 + hist[slot, 8]
    w0, w1, w2 = y[13], y[14], y[15]
    dy[13] = ut0 - (u1 * w2 - u2 * w1)
    dy[14] = ut1 - (u2 * w0 - u0 * w2)
    dy[15] = ut2 - (u0 * w1 - u1 * w0)
    wt0 = c0 * w0 + hist[slot, 12]
    wt1 = c0 * w1 + hist[slot, 13]
    wt2 = c0 * w2 + hist[slot, 14]
    jw0, jw1, jw2 = rho_j[0] * w0, rho_j[1] * w1, rho_j[2] * w2
    i0 = rho_j[0] * wt0 + (w1 * jw2 - w2 * jw1)
    i1 = rho_j[1] * wt1 + (w2 * jw0 - w0 * jw2)
    i2 = rho_j[2] * wt2 + (w0 * jw1 - w1 * jw0)
    for i in range(3):
        inertia = R[i, 0] * i0 + R[i, 1] * i1 + R[i, 2] * i2
        cross = dy[(i + 1) % 3] * y[7 + (i + 2) % 3] - dy[(i + 2) % 3] * y[7 + (i + 1) % 3]
        dy[10 + i] = -cross + inertia
    if record:
        out[slot, 0], out[slot, 1], out[slot, 2] = y[0], y[1], y[2]
        out[slot, 3], out[slot, 4], out[slot, 5] = pt0, pt1, pt2
        out[slot, 6], out[slot, 7], out[slot, 8] = a0, a1, a2
        out[slot, 9], out[slot, 10], out[slot, 11] = u0, u1, u2
        out[slot, 12], out[slot, 13], out[slot, 14] = ut0, ut1, ut2
        for i in range(3):
            out[slot, 15 + i] = x[3 + i]
            out[slot, 18 + i] = 0.0 if inextensible else c0 * x[3 + i] + hist[slot, 9 + i]
        out[slot, 21], out[slot, 22], out[slot, 23] = w0, w1, w2
        out[slot, 24], out[slot, 25], out[slot, 26] = wt0, wt1, wt2
    return True


@njit(cache=True)
def integrate_range(y, k_start, k_end, step_seg, step_h, step_first, seg_mass, seg_active, c0, hist, g_vec,
                    rho_a, rho_j, drag, rs, taus, kbt_eff, kse_eff, bbt, bse, inextensible, x, record, out, nodes,
                    nf, sigma, seg_mu):
    """RK4 over the spatial steps k_start..k_end-1 from the state y (NY) at step boundary k_start, in
    place: y ends at boundary k_end (before the point mass there, if any). Returns 0, or k + 1 for a
    strain solve that failed in step k.

    step_seg/step_h/step_first: each step's segment, length [m], and whether it opens its segment
    (a point mass seg_mass[seg] then jumps N by m (p_tt - g) before it). seg_active[seg, i]: tendon i
    passes the segment. With `record`, out[slot] gets each evaluation point's NREC values and
    nodes[k] the state y at step boundary k (the tip's too when k_end is the last boundary)."""
    nt = rs.shape[0]
    J = np.empty((6, 6))
    gg = np.empty(6)
    alen = np.ones(nt)
    R = np.empty((3, 3))
    P = np.empty((3, 3))
    A = np.empty((3, 3))
    mb = np.empty(3)
    nb = np.empty(3)
    ny = y.shape[0]
    k1 = np.zeros(ny)
    k2 = np.zeros(ny)
    k3 = np.zeros(ny)
    k4 = np.zeros(ny)
    yt = np.empty(ny)
    tau_local = np.empty(nt)
    active = np.zeros(nt, dtype=np.bool_)
    for k in range(k_start, k_end):
        seg = step_seg[k]
        for i in range(nt):
            active[i] = seg_active[seg, i]
        slot = 4 * k
        if step_first[k] and seg_mass[seg] > 0.0:
            for i in range(3):
                pt = c0 * y[i] + hist[slot, i]
                acc = c0 * pt + hist[slot, 3 + i]
                y[7 + i] += seg_mass[seg] * (acc - g_vec[i])
        if record:
            nodes[k, :] = y
        h = step_h[k]
        if not _rhs(y, k1, slot, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff, bbt,
                    bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg], tau_local):
            return k + 1
        for i in range(ny):
            yt[i] = y[i] + 0.5 * h * k1[i]
        if not _rhs(yt, k2, slot + 1, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff,
                    bbt, bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg],
                    tau_local):
            return k + 1
        for i in range(ny):
            yt[i] = y[i] + 0.5 * h * k2[i]
        if not _rhs(yt, k3, slot + 2, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff,
                    bbt, bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg],
                    tau_local):
            return k + 1
        for i in range(ny):
            yt[i] = y[i] + h * k3[i]
        if not _rhs(yt, k4, slot + 3, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff,
                    bbt, bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg],
                    tau_local):
            return k + 1
        for i in range(ny):
            y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        qn = math.sqrt(y[3] ** 2 + y[4] ** 2 + y[5] ** 2 + y[6] ** 2)
        for i in range(3, 7):
            y[i] /= qn
        for i in range(ny):
            if not np.isfinite(y[i]):
                return k + 1
        if record and k + 1 < step_seg.shape[0]:
            # where tendons end at the next node the strains jump there: the node's left-hand values
            # (this step's tendons) go into the slot of this step's last stage, which keeps nothing
            # else, for the history's one-sided interpolation (DynamicRod._history)
            following = step_seg[k + 1]
            ends_here = False
            for i in range(nt):
                if seg_active[following, i] != active[i]:
                    ends_here = True
            if ends_here:
                _rhs(y, k4, slot + 3, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff, bbt,
                     bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg],
                     tau_local)
    if record and k_end == step_seg.shape[0]:
        nodes[k_end, :] = y
        dummy = np.zeros(ny)
        seg = step_seg[k_end - 1]
        for i in range(nt):
            active[i] = seg_active[seg, i]
        _rhs(y, dummy, 4 * k_end, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, active, kbt_eff, kse_eff, bbt,
             bse, inextensible, x, J, gg, alen, R, P, A, mb, nb, record, out, nf, sigma, seg_mu[seg], tau_local)
    return 0


@njit(cache=True)
def residuals(z, bounds, p0, q0, step_seg, step_h, step_first, seg_mass, seg_active, c0, hist, g_vec, rho_a,
              rho_j, drag, rs, taus, kbt_eff, kse_eff, bbt, bse, inextensible, xs, y_scale, tip_scale, tip_force,
              tip_moment, tip_mass, out_r, nf, sigma, seg_mu, out, nodes, pinned, pin):
    """The multiple-shooting residual of z = (N(0), M(0), y at each inner junction) into out_r:
    scaled (end of piece j - start of piece j+1), then the scaled tip conditions. Returns 0, or
    j + 1 for an integration that failed in piece j. Every evaluation point's record goes into out
    and every node's state into nodes on the way (integrate_range's `record`): the converged z's
    pass is then the step's record, with no pass of its own.

    With `pinned` the tip is held at `pin` by an obstacle: z ends with the obstacle's force f on
    the tip (3 more unknowns), the force condition becomes N(L) = F_tip + f + m (g - p_tt) and
    p(L) = pin (3 more conditions, scaled by 1/L)."""
    pieces = bounds.shape[0] - 1
    last = z.shape[0] - 3
    ny = NY + nf
    y = np.empty(ny)
    for j in range(pieces):
        if j == 0:
            for i in range(ny):
                y[i] = 0.0
            y[0:3] = p0
            y[3:7] = q0
            y[7:13] = z[0:6]
        else:
            y[:] = z[6 + ny * (j - 1): 6 + ny * j]
        if integrate_range(y, bounds[j], bounds[j + 1], step_seg, step_h, step_first, seg_mass, seg_active, c0,
                           hist, g_vec, rho_a, rho_j, drag, rs, taus, kbt_eff, kse_eff, bbt, bse, inextensible,
                           xs[j], True, out, nodes, nf, sigma, seg_mu) != 0:
            return j + 1
        if j < pieces - 1:
            for i in range(ny):
                out_r[ny * j + i] = (y[i] - z[6 + ny * j + i]) * y_scale[i]
        else:
            tip = 4 * bounds[pieces]
            for i in range(3):
                pt = c0 * y[i] + hist[tip, i]
                acc = c0 * pt + hist[tip, 3 + i]
                held = z[last + i] if pinned else 0.0
                out_r[ny * j + i] = (y[7 + i] - (tip_force[i] + held + tip_mass * (g_vec[i] - acc))) * tip_scale[i]
                out_r[ny * j + 3 + i] = (y[10 + i] - tip_moment[i]) * tip_scale[3 + i]
                if pinned:
                    out_r[ny * j + 6 + i] = (y[i] - pin[i]) * y_scale[i]
    return 0


@njit(cache=True)
def broyden_iterations(z, r, out, nodes, H, tolerance, iterations, bounds, p0, q0, step_seg, step_h, step_first,
                       seg_mass, seg_active, c0, hist, g_vec, rho_a, rho_j, drag, rs, taus, kbt_eff, kse_eff, bbt,
                       bse, inextensible, xs, y_scale, tip_scale, tip_force, tip_moment, tip_mass, nf, sigma, seg_mu,
                       pinned, pin):
    """Up to `iterations` quasi-Newton steps on the residual from z (its residual r and records out,
    nodes given), in place on z, r, out, nodes and the inverse Jacobian H (DynamicRod._solve):
    delta = -H r, halved up to 5 times until the residual's norm falls, then Broyden's update of
    the inverse (Sherman-Morrison). Returns (status, steps accepted, passes): status 0 converged
    (|r| < tolerance), 1 no step reduced the residual (H is stale), 2 the update was singular (H
    must be estimated afresh; the step was taken), 3 out of iterations."""
    size = z.shape[0]
    trial = np.empty(size)
    r_trial = np.empty(size)
    out_trial = np.empty_like(out)
    nodes_trial = np.empty_like(nodes)
    passes = 0
    for it in range(iterations):
        norm = math.sqrt(r @ r)
        if norm < tolerance:
            return 0, it, passes
        delta = -(H @ r)
        accepted = False
        lam = 1.0
        for _ in range(6):
            for i in range(size):
                trial[i] = z[i] + lam * delta[i]
            status = residuals(trial, bounds, p0, q0, step_seg, step_h, step_first, seg_mass, seg_active, c0, hist,
                               g_vec, rho_a, rho_j, drag, rs, taus, kbt_eff, kse_eff, bbt, bse, inextensible, xs,
                               y_scale, tip_scale, tip_force, tip_moment, tip_mass, r_trial, nf, sigma, seg_mu,
                               out_trial, nodes_trial, pinned, pin)
            passes += 1
            if status == 0 and math.sqrt(r_trial @ r_trial) < norm:
                accepted = True
                break
            lam *= 0.5
        if not accepted:
            return 1, it, passes
        step = lam * delta
        h_change = H @ (r_trial - r)
        denominator = step @ h_change
        z[:] = trial
        r[:] = r_trial
        out[:, :] = out_trial
        nodes[:, :] = nodes_trial
        if abs(denominator) <= 1e-14 * math.sqrt(step @ step) * math.sqrt(h_change @ h_change):
            return 2, it + 1, passes
        H += np.outer((step - h_change) / denominator, step @ H)
    return (0 if math.sqrt(r @ r) < tolerance else 3), iterations, passes


@njit(cache=True)
def rotation_matrices(quaternions):
    """(n, 3, 3) rotation matrices of (n, 4) quaternions (w, x, y, z), normalised."""
    out = np.empty((quaternions.shape[0], 3, 3))
    for k in range(quaternions.shape[0]):
        rod.quat_to_matrix(quaternions[k], out[k])
    return out


@njit(cache=True)
def history_table(now, before, slots, c1, c2, d1, index, weight, ending, hist):
    """DynamicRod._history's arithmetic into hist (slots, 15): at each node-table row (the records
    at `slots` of this step, `now`, and the last, `before`) the known part c1 y(i-1) + c2 y(i-2) +
    d1 y_t(i-1) of p, p_t, u, v, w; then per step its node's, two interpolated midpoints' and its
    end's (`ending`: the near side's row where tendons end)."""
    rows = slots.shape[0]
    table = np.empty((rows, 15))
    for r in range(rows):
        a = slots[r]
        for k in range(5):
            value = (0, 3, 9, 15, 21)[k]
            rate = (3, 6, 12, 18, 24)[k]
            for i in range(3):
                table[r, 3 * k + i] = c1 * now[a, value + i] + c2 * before[a, value + i] + d1 * now[a, rate + i]
    n = index.shape[0]
    for k in range(n):
        for c in range(15):
            middle = 0.0
            for i in range(4):
                middle += weight[k, i] * table[index[k, i], c]
            hist[4 * k, c] = table[k, c]
            hist[4 * k + 1, c] = middle
            hist[4 * k + 2, c] = middle
            hist[4 * k + 3, c] = table[ending[k], c]
    for c in range(15):
        hist[4 * n, c] = table[n, c]


def _norm(v: np.ndarray) -> float:
    """The 2-norm of a vector (np.linalg.norm's checks cost more than the sum at this size)."""
    return math.sqrt(float(v @ v))


@dataclass(frozen=True)
class DynamicsSettings:
    """Time stepping and damping of the dynamic rod.

    time_step: dt [s]. alpha: BDF-alpha in [-0.5, 0]. bending_damping: B_bt of bending [N m^2 s]
    (torsion gets the same retardation time B/K: B_bt = bending_damping K_bt / EI); shear_damping:
    B_se of shear [N s] (extension alike, B_se = shear_damping K_se / GA); drag: c_d of the quadratic
    air drag per length of rod, f = -c_d |p_t| p_t [N s^2/m^3]."""
    time_step: float = 0.001
    alpha: float = -0.2
    bending_damping: float = 0.0
    shear_damping: float = 0.0
    drag: float = 0.0
    extrapolation: int = 2      # order of the predictor of each step's unknowns (1: linear, 2: quadratic)

    def __post_init__(self) -> None:
        if self.extrapolation not in (1, 2):
            raise ValueError(f"extrapolation must be 1 or 2, got {self.extrapolation}")
        if not (math.isfinite(self.time_step) and self.time_step > 0):
            raise ValueError(f"time_step must be > 0 s, got {self.time_step}")
        if not -0.5 <= self.alpha <= 0.0:
            raise ValueError(f"alpha must be within [-0.5, 0], got {self.alpha}")
        for name in ("bending_damping", "shear_damping", "drag"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @classmethod
    def from_config(cls, config: ArmConfig, **overrides) -> "DynamicsSettings":
        """The arm file's `dynamics` and `backbone.damping` blocks (DESIGN.md), with `overrides`."""
        damping, dynamics = config.backbone.damping, config.dynamics
        values = {"time_step": dynamics.time_step, "alpha": dynamics.alpha, "bending_damping": damping.bending,
                  "shear_damping": damping.shear, "drag": damping.drag}
        return cls(**{**values, **overrides})

    @property
    def coefficients(self) -> tuple[float, float, float, float]:
        """(c0, c1, c2, d1) of y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1)."""
        a, dt = self.alpha, self.time_step
        return (1.5 + a) / (dt * (1 + a)), -2.0 / dt, (0.5 + a) / (dt * (1 + a)), a / (1 + a)


@dataclass
class DynamicState:
    """The rod at time t; node arrays run base to tip over the step boundaries."""
    t: float                       # [s] since `rest`
    s: np.ndarray                  # (n,) arc length [m]
    positions: np.ndarray          # (n, 3) [m] contarm_base
    rotations: np.ndarray          # (n, 3, 3) body frames
    velocities: np.ndarray         # (n, 3) p_t [m/s] contarm_base
    angular_velocities: np.ndarray  # (n, 3) w [rad/s], body frame
    curvature: np.ndarray          # (n, 3) u [rad/m], body frame
    strain: np.ndarray             # (n, 3) v, body frame
    base_force: np.ndarray         # (3,) N(0) [N]
    base_moment: np.ndarray        # (3,) M(0) [N m]
    iterations: int                # rod pieces integrated so far
    loads: Loads                   # what acted over the step
    spacer_index: np.ndarray       # (k,) the spacers' rows in the node arrays

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]


class DynamicRod:
    """The arm's rod in time: `rest(loads)` at equilibrium, then `step(loads)` per time step.

    Each step's boundary-value problem is solved by multiple shooting: the rod is cut into
    `intervals` pieces whose start states are unknowns beside N(0), M(0), and Newton makes the
    pieces meet and the tip free. One piece would do in theory, but the implicit inertia term makes
    the s-ODE grow like exp(kappa s), kappa = (rho A c0^2 / EI)^(1/4): at dt = 1 ms on a 0.3 m,
    1 mm steel rod kappa L ~ 12, and the tip's sensitivity to the base (e^12) leaves single shooting
    no digits. Pieces with kappa l <= 4 (e^4 ~ 55) keep every Jacobian well conditioned.

    Parameters
    ----------
    config : ArmConfig
        The arm (sections, tendons, backbone, spacers as point masses, gravity).
    settings : DynamicsSettings
        Time step, alpha, damping, drag.
    step : float
        Largest spatial RK4 step [m]. The default, DEFAULT_STEP (30 mm, about the spacer spacing):
        on roboarm.yaml a tendon step's tip stays within 0.04 mm of the solution at 3.75 mm (7 um at
        15 mm; the solution converges at about third order in the step).
    inextensible : bool
        v = e3 (no shear, no extension).
    tolerance : float
        On the scaled residual (tip: |dN| L^2/EI, |dM| L/EI; junctions: |dp|/L, |dq|, and the same).
        The default, 1e-5, moves RoboArm's tip by under 0.4 um against 1e-6 (the statics'), far
        below the spatial error at the default step, and saves about one pass a step.
    jacobian_refresh : int
        Steps after which the Jacobian is estimated afresh (finite differences, about 18 passes on
        RoboArm), 0: only when Broyden's updates stop finding a step down. Broyden's rank-one
        updates keep the inverse Jacobian right along the steps taken, and it drifts in the other
        directions as the rod moves; a fresh one every 20 steps (0.1 s at 5 ms) saves more passes
        than it costs (bench/dynamics_speed.py).
    intervals : int, optional
        Shooting pieces; default from kappa L / 4.

    Raises
    ------
    ConvergenceError
        From `rest` or `step` when Newton does not converge (the state stays at the last step).
    """

    def __init__(self, config: ArmConfig, settings: DynamicsSettings = DynamicsSettings(), step: float = DEFAULT_STEP,
                 inextensible: bool = False, tolerance: float = 1e-5, max_iterations: int = 40,
                 intervals: int | None = None, jacobian_refresh: int = 20) -> None:
        self.config, self.settings = config, settings
        self.inextensible, self.tolerance, self.max_iterations = bool(inextensible), tolerance, max_iterations
        if not (isinstance(jacobian_refresh, int) and jacobian_refresh >= 0):
            raise ValueError(f"jacobian_refresh must be a whole number of steps >= 0, got {jacobian_refresh}")
        self.jacobian_refresh = jacobian_refresh
        self._steps_since_estimate = 0
        layout = StaticSolver(config, step=step, inextensible=inextensible)   # segments and spacers: the statics'
        self._static = layout
        seg_s, seg_steps = layout._seg_s, layout._seg_steps
        self._rs, ends = layout._rs, layout._ends
        self._ends = ends
        self._n_steps = n = int(seg_steps.sum())
        self._n_slots = 4 * n + 1
        self._step_seg = np.repeat(np.arange(len(seg_steps)), seg_steps).astype(np.int64)
        self._step_h = np.repeat(np.diff(seg_s) / seg_steps, seg_steps)
        starts = np.concatenate([[0], np.cumsum(seg_steps)])
        self._step_first = np.zeros(n, dtype=np.bool_)
        self._step_first[starts[:-1]] = True
        self.s = np.concatenate([[0.0], np.cumsum(self._step_h)])
        self._seg_active = np.array([[e >= b - 1e-12 for e in ends] for b in seg_s[1:]], dtype=np.bool_)
        self._seg_active = self._seg_active.reshape(len(seg_steps), len(ends))
        # tendon-spacer friction: each segment's section's mu; the capstan exponents join the state
        section = np.searchsorted(config.section_ends, seg_s[:-1] + 1e-12, side="right")
        mu = np.asarray(config.section_friction or [0.0] * len(config.section_lengths), float)
        self._seg_mu = mu[np.minimum(section, len(config.section_ends) - 1)]
        self._nf = len(ends) if np.any(self._seg_mu > 0) else 0
        self._ny = NY + self._nf
        self._sigma = np.zeros(len(ends))         # smoothed sliding sign per tendon (+1: pulled in)
        self.sliding_scale = 1e-4                 # [m/s]: sliding slower than this counts as partly stuck
        spacers = config.spacer_positions()
        self._seg_mass = np.array([config.spacer_mass if k > 0 and np.any(np.abs(spacers - a) < 1e-9) else 0.0
                                   for k, a in enumerate(seg_s[:-1])])
        self._node_mass = np.zeros(n + 1)
        self._node_mass[starts[:-1]] = self._seg_mass
        self._tip_spacer = config.spacer_mass if np.any(np.abs(spacers - config.length) < 1e-9) else 0.0
        bb = config.backbone
        self._kbt, self._kse = bb.bending_stiffness, bb.shear_stiffness
        self._bbt = settings.bending_damping * self._kbt / self._kbt[0]
        self._bse = settings.shear_damping * self._kse / self._kse[0]
        self._rho_a = bb.mass_per_length
        # rho J: the cross-section's second moments times density (I, I, 2 I for a round rod)
        self._rho_j = bb.density * np.array([bb.second_moment, bb.second_moment, bb.polar_moment])
        self._p0 = config.base_position.astype(float)
        self._q0 = quaternion_from_matrix(config.base_rotation)
        L, EI = config.length, float(self._kbt[0])
        if intervals is None:
            smeared = self._rho_a + config.spacer_mass * len(spacers) / L
            kappa = (smeared * settings.coefficients[0] ** 2 / EI) ** 0.25
            intervals = int(np.clip(np.ceil(kappa * L / 4.0), 1, n))
        self.intervals = int(intervals)
        self._bounds = np.round(np.linspace(0, n, self.intervals + 1)).astype(np.int64)
        # scales: y = (p, q, N, M, w) -> dimensionless; w by dt (the rotation it makes in one step)
        self._y_scale = np.concatenate([np.full(3, 1.0 / L), np.ones(4), np.full(3, L * L / EI), np.full(3, L / EI),
                                        np.full(3, settings.time_step), np.ones(self._nf)])
        self._tip_scale = np.concatenate([np.full(3, L * L / EI), np.full(3, L / EI)])
        self._x = np.tile(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), (self.intervals, 1))
        self._inverse_jacobian: np.ndarray | None = None   # of the residual in z, kept between steps
        self._pass_key = None     # (loads, c0, pin, hist, the arguments of a pass they make): _pass_arguments
        self.obstacle: SphereObstacle | None = None   # a rigid sphere the tip sticks to (see `step`)
        self._pin: np.ndarray | None = None           # where the obstacle holds the tip [m], or None
        self.contact_tolerance = 1e-6                 # [m] a released tip deeper than this re-enters
        self.t = 0.0
        self.state: DynamicState | None = None
        self.integrations = 0     # rod lengths integrated (a piece counts its fraction)
        self._stencils = self._midpoint_stencils()     # the history's interpolation, fixed by the layout

    # -- unknowns: z = (N(0), M(0), y at each inner junction) ------------------------------------
    def _start_of(self, z, j) -> np.ndarray:
        if j == 0:
            y = np.zeros(self._ny)
            y[0:3], y[3:7], y[7:13] = self._p0, self._q0, z[0:6]
            return y
        ny = self._ny
        return z[6 + ny * (j - 1): 6 + ny * j].copy()

    def _piece(self, z, j, loads, c0, hist):
        """Integrate piece j from its start in z, unrecorded (the finite-difference Jacobian's
        columns): the end state, or None."""
        g = self.config.gravity if loads.gravity else np.zeros(3)
        y = self._start_of(z, j)
        k0, k1 = self._bounds[j], self._bounds[j + 1]
        out, nodes = np.zeros((1, NREC)), np.zeros((1, self._ny))
        status = integrate_range(
            y, k0, k1, self._step_seg, self._step_h, self._step_first, self._seg_mass, self._seg_active, c0, hist,
            np.asarray(g, float), self._rho_a, self._rho_j, self.settings.drag if c0 > 0 else 0.0, self._rs,
            np.ascontiguousarray(loads.tensions, dtype=float), self._kbt + c0 * self._bbt, self._kse + c0 * self._bse,
            self._bbt, self._bse, self.inextensible, self._x[j], False, out, nodes, self._nf, self._sigma,
            self._seg_mu)
        self.integrations += 1
        return None if status else y

    def _piece_residual(self, j, y_end, z, loads, c0, hist) -> np.ndarray:
        if j < self.intervals - 1:
            return (y_end - self._start_of(z, j + 1)) * self._y_scale
        g = self.config.gravity if loads.gravity else np.zeros(3)
        tip = 4 * self._n_steps
        pt = c0 * y_end[0:3] + hist[tip, 0:3]
        acc = c0 * pt + hist[tip, 3:6]
        mass = float(loads.tip_mass) + self._tip_spacer
        held = z[-3:] if self._pin is not None else np.zeros(3)
        r = np.concatenate([y_end[7:10] - (np.asarray(loads.tip_force, float) + held + mass * (g - acc)),
                            y_end[10:13] - np.asarray(loads.tip_moment, float)])
        if self._pin is None:
            return r * self._tip_scale
        return np.concatenate([r * self._tip_scale, (y_end[0:3] - self._pin) * self._y_scale[0:3]])

    def _pass_arguments(self, loads, c0, hist) -> tuple:
        """What a pass needs besides z and its outputs, in `residuals`' order, split where the
        residual goes (before, between, after); kept while the loads, c0, the pin and the history are
        the same (every pass of a step: the key holds them, so their identities cannot be reused)."""
        key = self._pass_key
        if key is None or key[0] is not loads or key[1] != c0 or key[2] is not self._pin or key[3] is not hist:
            g = self.config.gravity if loads.gravity else np.zeros(3)
            pinned = self._pin is not None
            before = (self._bounds, self._p0, self._q0, self._step_seg, self._step_h, self._step_first, self._seg_mass,
                      self._seg_active, float(c0), hist, np.asarray(g, float), self._rho_a, self._rho_j,
                      self.settings.drag if c0 > 0 else 0.0, self._rs, np.ascontiguousarray(loads.tensions, dtype=float),
                      self._kbt + c0 * self._bbt, self._kse + c0 * self._bse, self._bbt, self._bse, self.inextensible,
                      self._x, self._y_scale, self._tip_scale, np.asarray(loads.tip_force, float),
                      np.asarray(loads.tip_moment, float), float(loads.tip_mass) + self._tip_spacer)
            between = (self._nf, self._sigma, self._seg_mu)
            after = (pinned, self._pin if pinned else np.zeros(3))
            self._pass_key = key = (loads, c0, self._pin, hist, before, between, after)
        return key[4], key[5], key[6]

    def _residual(self, z, loads, c0, hist):
        """The scaled residual of z (one compiled pass over every piece) and the pass's record
        (out, nodes: what `_state` and the next step's history read), or None."""
        before, between, after = self._pass_arguments(loads, c0, hist)
        r = np.empty(len(z))
        out, nodes = np.empty((self._n_slots, NREC)), np.empty((self._n_steps + 1, self._ny))
        self.integrations += self.intervals
        status = residuals(np.ascontiguousarray(z, dtype=float), *before, r, *between, out, nodes, *after)
        return None if status else (r, out, nodes)

    def _unknown_scale(self) -> np.ndarray:
        scale = [self._tip_scale, np.tile(self._y_scale, self.intervals - 1)]
        return np.concatenate(scale + ([self._tip_scale[0:3]] if self._pin is not None else []))

    def _fd_jacobian(self, z, r0, loads, c0, hist):
        """Block-bidiagonal: piece j's residual depends on its start (integrated) and the next start (-I)."""
        size = len(z)
        J = np.zeros((size, size))
        scale = self._unknown_scale()
        ny = self._ny
        tip_rows = 9 if self._pin is not None else 6
        rows = [slice(ny * j, ny * (j + 1)) if j < self.intervals - 1 else slice(ny * j, ny * j + tip_rows)
                for j in range(self.intervals)]
        for j in range(self.intervals):
            cols = range(0, 6) if j == 0 else range(6 + ny * (j - 1), 6 + ny * j)
            for c in cols:
                h = 1e-7 / scale[c] * max(1.0, abs(z[c]) * scale[c])
                moved = z.copy()
                moved[c] += h
                y_end = self._piece(moved, j, loads, c0, hist)
                if y_end is None:
                    return None
                J[rows[j], c] = (self._piece_residual(j, y_end, moved, loads, c0, hist) - r0[rows[j]]) / h
            if j < self.intervals - 1:
                nxt = slice(6 + ny * j, 6 + ny * (j + 1))
                J[rows[j], nxt] = -np.diag(self._y_scale)
        if self._pin is not None:     # the obstacle's force enters the tip's force condition linearly
            first = ny * (self.intervals - 1)
            J[first:first + 3, size - 3:] = -np.diag(self._tip_scale[0:3])
        return J

    def _solve(self, guess, loads: Loads, c0: float, hist, evaluated=None):
        """Newton (Broyden between Jacobian estimates) on z from `guess` (whose `_residual` may be
        `evaluated` already); the converged z and its pass's records, or raises ConvergenceError.

        Broyden's update is applied to the inverse Jacobian H (Sherman-Morrison: H += (s - H y)
        s^T H / (s^T H y), s the step, y the residual's change; the same iterates as updating J),
        so that an iteration costs one residual pass and a matrix-vector product, not a solve. The
        iterations run compiled (`broyden_iterations`); a stale or singular H is estimated afresh
        here by finite differences."""
        z = np.array(guess, float)
        evaluated = self._residual(z, loads, c0, hist) if evaluated is None else evaluated
        if evaluated is None:
            raise ConvergenceError(f"dynamic step at t = {self.t:.4f} s: the integration failed at the guess")
        r, out, nodes = (np.array(a) for a in evaluated)
        H, fresh, left = self._inverse_jacobian, False, self.max_iterations
        before, between, after = self._pass_arguments(loads, c0, hist)
        while left > 0 and _norm(r) >= self.tolerance:
            if H is None:
                J = self._fd_jacobian(z, r, loads, c0, hist)
                if J is None:
                    break
                try:
                    H, fresh = np.linalg.inv(J), True
                except np.linalg.LinAlgError:
                    break
                self._steps_since_estimate = 0
            status, accepted, passes = broyden_iterations(z, r, out, nodes, H, self.tolerance, left, *before,
                                                          *between, *after)
            self.integrations += passes * self.intervals
            left -= max(accepted, 1)
            if status == 1 and fresh and accepted == 0:
                break                   # not even a fresh Jacobian finds a step down
            if status in (1, 2):
                H = None                # stale or singular: estimate afresh
            fresh = fresh and accepted == 0
        if _norm(r) >= self.tolerance:
            raise ConvergenceError(f"dynamic step at t = {self.t:.4f} s did not converge "
                                   f"(scaled residual {_norm(r):.2e})")
        self._inverse_jacobian = H
        return z, out, nodes

    # -- public -------------------------------------------------------------------------
    def rest(self, loads: Loads) -> DynamicState:
        """Start at the static equilibrium under `loads`, at rest, t = 0 (the static solver's shape
        as the first guess, then the same equations with every time derivative zero)."""
        static = self._static.solve(loads)
        z = [static.base_force, static.base_moment]
        for k in self._bounds[1:-1]:
            z.append(np.concatenate([static.positions[k], quaternion_from_matrix(static.rotations[k]),
                                     static.combined_force[k], static.combined_moment[k], np.zeros(3),
                                     np.zeros(self._nf)]))
        self._inverse_jacobian, self._pin, self._steps_since_estimate = None, None, 0
        self._sigma = np.zeros(len(self._rs))   # at rest nothing slides (a second rest must not see the last run's)
        z, out, nodes = self._solve(np.concatenate(z), loads, 0.0, np.zeros((self._n_slots, 15)))
        self._inverse_jacobian = None   # the static Jacobian says nothing about a dynamic step
        self.t = 0.0
        for rec in (out,):      # at rest: every rate zero (p_t, p_tt, u_t, v_t, w, w_t)
            rec[:, 3:9] = 0.0
            rec[:, 12:15] = 0.0
            rec[:, 18:27] = 0.0
        self._current, self._previous = out, out.copy()
        self._unknowns = [z, z, z]
        self.state = self._state(out, nodes, z, loads)
        self._lengths = self.tendon_lengths()
        return self.state

    def _midpoint_stencils(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For each step's midpoint: 4 rows of the history's node table and their Lagrange weights
        (cubic), the nodes taken from the step's own stretch of rod between tendon ends; each step's
        end row; and the record slots the table's rows are read from.

        Where tendons end the strains jump (their moment stops), so a field interpolated across the
        end, or a step's last stage given the far side's value, carries an O(1) error into the
        evaluation points beside it and makes the whole solution first order in the step. The node
        table therefore has each end node twice: rows 0..n the values from the node onward (the
        record of the step that starts there), rows n + 1 + j the values up to end node j (the
        record left by the step that ends there). Within a stretch the fields are smooth and the
        interpolation fourth order; a stretch of fewer than 4 nodes takes all it has."""
        n, s = self._n_steps, self.s
        ends = sorted({int(np.argmin(np.abs(s - e))) for e in self._ends} - {0, n})
        breaks = [0, *ends, n]
        left_row = {node: n + 1 + j for j, node in enumerate(ends)}
        index = np.empty((n, 4), dtype=int)
        weight = np.zeros((n, 4))
        for k in range(n):
            low = max(b for b in breaks if b <= k)
            high = min(b for b in breaks if b >= k + 1)
            count = min(4, high - low + 1)
            first = int(np.clip(k - (count - 2) // 2 if count > 2 else k, low, high - count + 1))
            nodes = np.arange(first, first + count)
            x, xm = s[nodes], 0.5 * (s[k] + s[k + 1])
            for i in range(count):
                others = [j for j in range(count) if j != i]
                weight[k, i] = np.prod([(xm - x[j]) / (x[i] - x[j]) for j in others])
            rows = [left_row.get(int(node), int(node)) if node == high else int(node) for node in nodes]
            index[k] = np.pad(rows, (0, 4 - count), mode="edge")
        ending = np.array([left_row.get(k + 1, k + 1) for k in range(n)], dtype=np.int64)
        # the table's slots: each node's own record, then the end nodes' left-hand records (the slot
        # of the last stage of the step that ends there), in the order of their rows
        steps_ending = np.flatnonzero(ending > n)
        order = np.argsort(ending[steps_ending])
        slots = np.concatenate([4 * np.arange(n + 1), 4 * steps_ending[order] + 3]).astype(np.int64)
        return index.astype(np.int64), weight, ending, slots

    def _history(self) -> np.ndarray:
        """(slots, 15): p_h, pt_h, u_h, v_h, w_h from the last two steps.

        The time-discrete fields live on the nodes (step boundaries): RK4's midpoint stages take
        theirs by cubic interpolation, its last stage the next node's (from the near side where
        tendons end there: `_midpoint_stencils`). (A history of each stage's own intermediate state
        would give every slot a field of its own, and the differences between them an undamped
        spurious mode.)"""
        index, weight, ending, slots = self._stencils
        _, c1, c2, d1 = self.settings.coefficients
        hist = np.empty((self._n_slots, 15))
        history_table(self._current, self._previous, slots, c1, c2, d1, index, weight, ending, hist)
        return hist

    def step(self, loads: Loads) -> DynamicState:
        """Advance one time step under `loads` (held over the step); raises ConvergenceError.

        With an `obstacle` (a rigid sphere, contact.py) the contact sticks, as in the statics'
        StickingContact: a step whose free tip would end inside the sphere is solved again with the
        tip pinned where its path over the step met the surface (the tip's momentum taken by the
        obstacle: an inelastic impact), and the pin holds, the obstacle supplying whatever force f
        keeps it there, until f would pull (f . n < 0, n the outward normal) and the free step stays
        outside (the statics' rule: a pin whose free step would enter holds, whatever f's sign).
        `contact_force` is f [N] (zero when free)."""
        if self.state is None:
            raise RuntimeError("call rest() first")
        c0 = self.settings.coefficients[0]
        self.t += self.settings.time_step
        hist = self._history()
        saved = (self._pin, self._unknowns, self._inverse_jacobian)
        self._steps_since_estimate += 1
        if self.jacobian_refresh and self._steps_since_estimate >= self.jacobian_refresh:
            self._inverse_jacobian = None       # estimated afresh at this step's guess
        try:
            z, out, nodes = self._advance(loads, c0, hist)
            if self.obstacle is not None and self._pin is None and self.obstacle.inside(nodes[-1, 0:3]):
                z, out, nodes = self._impact(loads, c0, hist, z, nodes[-1, 0:3].copy())
            elif self._pin is not None and (self.obstacle is None
                                            or z[-3:] @ self.obstacle.normal(self._pin) < 0):
                held = (z, out, nodes, self._pin, self._unknowns, self._inverse_jacobian)
                self._release(z)
                z, out, nodes = self._advance(loads, c0, hist)
                if self.obstacle is not None and self.obstacle.depth(nodes[-1, 0:3]) > self.contact_tolerance:
                    # released, the tip would enter again: still held (the force's sign was noise;
                    # the depth's tolerance: the pin is held to the solver's tolerance, the tip may
                    # start a fraction of a micrometre within)
                    z, out, nodes, self._pin, self._unknowns, self._inverse_jacobian = held
        except ConvergenceError:
            self.t -= self.settings.time_step
            self._pin, self._unknowns, self._inverse_jacobian = saved
            raise
        self._previous, self._current = self._current, out
        self._unknowns = [*self._unknowns[-2:], z]
        self.state = self._state(out, nodes, z, loads)
        if self._nf:
            lengths = self.tendon_lengths()
            # the tendon slides toward the base (is pulled in) when its path shortens; its friction
            # direction is that of the last step (explicit: a lag of one step, dt)
            speed = -(lengths - self._lengths) / self.settings.time_step
            self._sigma = np.tanh(speed / self.sliding_scale)
            self._lengths = lengths
        return self.state

    def _advance(self, loads: Loads, c0: float, hist) -> tuple:
        """The step's z and records from the unknowns extrapolated from the last steps (quadratic
        once there are three; the last step's own if the extrapolation cannot even be integrated)."""
        z1, z2, z3 = self._unknowns[-1], self._unknowns[-2], self._unknowns[-3]
        guess = 3.0 * z1 - 3.0 * z2 + z3 if self.settings.extrapolation == 2 else 2.0 * z1 - z2
        evaluated = self._residual(guess, loads, c0, hist)
        if evaluated is None:
            guess = z1
        return self._solve(guess, loads, c0, hist, evaluated)

    def _impact(self, loads: Loads, c0: float, hist, z_free, free_tip) -> tuple:
        """The step on which the tip meets the obstacle, pinned at the touch point. The pin stops the
        tip's momentum within one step: the axial stiffness of the nearly inextensible rod makes that
        a stiff, strongly coupled change, from which the first Newton step overshoots (the residual
        grows tenfold before it converges quadratically), so the backtracking of `_solve` would
        refuse it. Plain Newton, with the Jacobian estimated afresh at every iterate, takes it (about
        5 iterations, once per contact); its last Jacobian starts the next steps' Broyden updates."""
        touch = self._touch_point(self.state.tip_position, free_tip)
        self._hold(touch, z_free)
        z = self._unknowns[-1].copy()
        for _ in range(self.max_iterations):
            evaluated = self._residual(z, loads, c0, hist)
            if evaluated is None:
                break
            r = evaluated[0]
            if _norm(r) < self.tolerance:
                return self._solve(z, loads, c0, hist, evaluated)   # converged: records, H kept
            J = self._fd_jacobian(z, r, loads, c0, hist)
            if J is None:
                break
            try:
                self._inverse_jacobian = np.linalg.inv(J)
            except np.linalg.LinAlgError:
                break
            z = z - self._inverse_jacobian @ r
        raise ConvergenceError(f"dynamic step at t = {self.t:.4f} s: the tip's impact on the obstacle at "
                               f"{np.round(touch * 1000, 2).tolist()} mm did not converge")

    def _hold(self, pin: np.ndarray, z_free: np.ndarray) -> None:
        """Pin the tip at `pin`: the obstacle's force joins the unknowns (zero to start), the free
        step's z the guess; the Jacobian is estimated afresh for the larger system."""
        self._pin = np.asarray(pin, float).copy()
        start = np.concatenate([z_free, np.zeros(3)])
        self._unknowns = [start, start, start]
        self._inverse_jacobian = None

    def _release(self, z_pinned: np.ndarray) -> None:
        self._pin = None
        start = z_pinned[:-3].copy()
        self._unknowns = [start, start, start]
        self._inverse_jacobian = None

    def _touch_point(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """Where the segment from the tip's last position `start` to its free `end` (inside) meets the
        sphere: |start + t (end - start) - c| = R for the smallest t in [0, 1] (start, if it lies
        within already: an obstacle placed on the tip holds it where it is)."""
        if self.obstacle.inside(start):
            return np.asarray(start, float).copy()
        d, m = np.asarray(end, float) - start, np.asarray(start, float) - np.asarray(self.obstacle.center, float)
        a, b, c = d @ d, 2.0 * (m @ d), m @ m - self.obstacle.radius ** 2
        t = (-b - math.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)
        return start + float(np.clip(t, 0.0, 1.0)) * d

    @property
    def in_contact(self) -> bool:
        return self._pin is not None

    @property
    def contact_force(self) -> np.ndarray:
        """The obstacle's force on the tip [N] at the last step (zeros when free)."""
        if self._pin is None or self.state is None:
            return np.zeros(3)
        return self._unknowns[-1][-3:].copy()

    def _state(self, out, nodes, z, loads) -> DynamicState:
        self._node_states = nodes.copy()
        self._sigma_used = self._sigma.copy()
        slots = 4 * np.arange(self._n_steps + 1)
        return DynamicState(
            t=self.t, s=self.s.copy(), positions=nodes[:, 0:3].copy(), rotations=rotation_matrices(np.ascontiguousarray(nodes[:, 3:7])),
            velocities=out[slots, 3:6].copy(), angular_velocities=out[slots, 21:24].copy(),
            curvature=out[slots, 9:12].copy(), strain=out[slots, 15:18].copy(),
            base_force=z[0:3].copy(), base_moment=z[3:6].copy(), iterations=self.integrations, loads=loads,
            spacer_index=self._static._spacer_index.copy())

    def tendon_lengths(self) -> np.ndarray:
        """(r,) path length of each tendon from the base to its end [m]: |v + u x r_i| integrated
        over the nodes it passes (trapezoid)."""
        st = self.state
        u, v, r = st.curvature[:, None, :], st.strain[:, None, :], self._rs[None, :, :]
        # v + u x r_i, by components (np.cross's broadcasting costs more than the arithmetic here)
        a0 = v[..., 0] + u[..., 1] * r[..., 2] - u[..., 2] * r[..., 1]
        a1 = v[..., 1] + u[..., 2] * r[..., 0] - u[..., 0] * r[..., 2]
        a2 = v[..., 2] + u[..., 0] * r[..., 1] - u[..., 1] * r[..., 0]
        lengths = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)           # (nodes, r)
        passes = st.s[:, None] <= self._ends[None, :] + 1e-12
        ds = np.diff(st.s)[:, None]
        segment = 0.5 * (lengths[1:] + lengths[:-1]) * ds * (passes[1:] & passes[:-1])
        return segment.sum(axis=0)

    def tendon_tensions(self) -> np.ndarray:
        """(n, r) each tendon's tension at every node [N]: the base tension decayed or grown along
        it by the capstan law (the base tension where there is no friction; 0 past its end)."""
        st = self.state
        taus = np.asarray(st.loads.tensions, float)
        passes = st.s[:, None] <= self._ends[None, :] + 1e-12
        if not self._nf:
            return np.where(passes, taus[None, :], 0.0)
        exponent = self._node_states[:, NY:NY + self._nf]
        return np.where(passes, taus[None, :] * np.exp(-self._sigma_used[None, :] * exponent), 0.0)

    def energy(self, loads: Loads) -> dict:
        """Kinetic, elastic and gravitational energy [J] of the current state (trapezoid over the
        nodes; point masses at their nodes). Tendon tensions are not counted: with tensions the
        actuators do work, and this is not the conserved quantity."""
        st = self.state
        v_rel = st.strain - np.array([0.0, 0.0, 1.0])
        line_kinetic = 0.5 * self._rho_a * np.sum(st.velocities ** 2, axis=1) \
            + 0.5 * np.sum(self._rho_j * st.angular_velocities ** 2, axis=1)
        line_elastic = 0.5 * np.sum(self._kbt * st.curvature ** 2, axis=1) \
            + (0.0 if self.inextensible else 0.5 * np.sum(self._kse * v_rel ** 2, axis=1))
        g = self.config.gravity if loads.gravity else np.zeros(3)
        line_gravity = -self._rho_a * (st.positions @ g)
        kinetic, elastic, gravity = (float(np.trapezoid(f, st.s)) for f in (line_kinetic, line_elastic, line_gravity))
        masses = self._node_mass.copy()
        masses[-1] += loads.tip_mass + self._tip_spacer
        kinetic += float(0.5 * masses @ np.sum(st.velocities ** 2, axis=1))
        gravity += float(-(masses * (st.positions @ g)).sum())
        return {"kinetic": kinetic, "elastic": elastic, "gravity": gravity, "total": kinetic + elastic + gravity}
