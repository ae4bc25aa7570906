"""The compiled generalised force of paper eq. (2): pair law, slider bonds, grip contacts.

Each kernel names its source: the pair force of paper eq. (3) and its exact potential
(:mod:`macromol.core.forcelaw`, the staircase law too), the slider law's slip
(:mod:`macromol.core.slider`), the grip contact (Adams IMPACT normal force, regularised
Coulomb or elastic-stick friction, :mod:`macromol.core.contact`, :mod:`macromol.core.stick`)
and :func:`generalized_force`, which sums them into Q and the aux vector
(:data:`macromol.backends.layout.AUX_NAMES`). :func:`contact_forces` is public: the LAMMPS
back end computes its normal force with it.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..layout import (AUX_CONTACT_TORQUE_LEFT, AUX_CONTACT_TORQUE_RIGHT, AUX_DRIVEN_POWER, AUX_DRIVE_TORQUE,
                      AUX_D_CONTACT, AUX_D_FRICTION, AUX_D_GRIP, AUX_D_PAIR, AUX_KE, AUX_TORQUE, AUX_U_CONTACT,
                      AUX_U_GRAVITY, AUX_U_PAIR, AUX_U_SPRING)
from .arrays import BATCH, KERNEL

__all__ = ['fill_positions', 'slider_commit', 'slider_reset', 'STICK_MIN_PENETRATION', 'stick_commit', 'stick_reset', 'contact_forces', 'generalized_force']


# =============================================================================================
# state → particle positions and velocities (columns 0:3 and 3:6 of m.state)
# =============================================================================================
@njit(**KERNEL, inline="always")
def _row(i):
    """Offset of particle i's row in the flat state view. Unsigned, so numba emits no
    negative-index wraparound code for the W[...] accesses (measurably faster)."""
    return np.uint64(i) * np.uint64(9)


@njit(**KERNEL)
def fill_positions(q, theta_R, m):
    """Positions of all particles into ``m.state[:, 0:3]`` (free from q, glued right turned by θ_R about x)."""
    W = m.state.reshape(m.state.size)  # flat view: row i at 9 i
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    rest = m.rest
    for i in range(m.glued_left.shape[0]):
        p = m.glued_left[i]
        b = _row(p)
        W[b] = rest[p, 0]
        W[b + u1] = rest[p, 1]
        W[b + u2] = rest[p, 2]
    free = m.free
    for s in range(free.shape[0]):
        b = _row(free[s])
        W[b] = q[3 * s]
        W[b + u1] = q[3 * s + 1]
        W[b + u2] = q[3 * s + 2]
    nr = m.glued_right.shape[0]
    if nr:
        c = math.cos(theta_R)
        sn = math.sin(theta_R)
        gr = m.glued_right_rest
        for r in range(nr):
            b = _row(m.glued_right[r])
            W[b] = gr[r, 0]
            W[b + u1] = c * gr[r, 1] - sn * gr[r, 2]
            W[b + u2] = sn * gr[r, 1] + c * gr[r, 2]


@njit(**KERNEL)
def fill_state(q, v, theta_R, omega_R, m):
    """Positions, velocities and zeroed forces of all particles into ``m.state``.

    One pass writing whole rows (free, glued left, glued right partition the particles):
    the state of a large model lives in L2, and each extra pass over it costs as much as
    the pair work of a few hundred pairs.
    """
    W = m.state.reshape(m.state.size)
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    u3 = np.uint64(3)
    u4 = np.uint64(4)
    u5 = np.uint64(5)
    u6 = np.uint64(6)
    u7 = np.uint64(7)
    u8 = np.uint64(8)
    free = m.free
    for s in range(free.shape[0]):
        b = _row(free[s])
        W[b] = q[3 * s]
        W[b + u1] = q[3 * s + 1]
        W[b + u2] = q[3 * s + 2]
        W[b + u3] = v[3 * s]
        W[b + u4] = v[3 * s + 1]
        W[b + u5] = v[3 * s + 2]
        W[b + u6] = 0.0
        W[b + u7] = 0.0
        W[b + u8] = 0.0
    rest = m.rest
    for i in range(m.glued_left.shape[0]):
        p = m.glued_left[i]
        b = _row(p)
        W[b] = rest[p, 0]  # the left grip of the clamped scene is fixed
        W[b + u1] = rest[p, 1]
        W[b + u2] = rest[p, 2]
        for c in range(3, 9):
            W[b + np.uint64(c)] = 0.0
    nr = m.glued_right.shape[0]
    if nr:
        c = math.cos(theta_R)
        sn = math.sin(theta_R)
        gr = m.glued_right_rest
        for r in range(nr):
            b = _row(m.glued_right[r])
            y = c * gr[r, 1] - sn * gr[r, 2]
            z = sn * gr[r, 1] + c * gr[r, 2]
            W[b] = gr[r, 0]
            W[b + u1] = y
            W[b + u2] = z
            # rigid rotation about x: v = ω x̂ × p
            W[b + u3] = 0.0
            W[b + u4] = omega_R * (-z)
            W[b + u5] = omega_R * y
            W[b + u6] = 0.0
            W[b + u7] = 0.0
            W[b + u8] = 0.0


# =============================================================================================
# pair force law, paper eq. (3)
# =============================================================================================
@njit(**KERNEL, inline="always")
def _step(x, x0, h0, x1, h1):
    """Adams STEP(x, x0, h0, x1, h1) and its derivative (core.step)."""
    w = x1 - x0
    d = min(max((x - x0) / w, 0.0), 1.0)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d), (h1 - h0) * 6.0 * d * (1.0 - d) / w


@njit(**KERNEL, inline="always")
def envelope(xi, xi_s, xi_R):
    """STEP(ξ, R s, 1, R, 0) and its derivative (Adams STEP, cubic; 1 below R s, 0 above R)."""
    return _step(xi, xi_s, 1.0, xi_R, 0.0)


@njit(**KERNEL, inline="always")
def _sawtooth(z, a, eps):
    """Unit C¹ sawtooth and its slope (:func:`macromol.core.forcelaw.sawtooth`)."""
    zr = z - math.floor(z + 0.5)
    if abs(zr) <= a:
        return zr, 1.0
    t = (zr - a) / eps if zr > a else (zr + 1.0 - a) / eps
    p = a * (4.0 * t * t * t - 6.0 * t * t + 1.0) + eps * (2.0 * t * t * t - 3.0 * t * t + t)
    dp = (a * (12.0 * t * t - 12.0 * t) + eps * (6.0 * t * t - 6.0 * t + 1.0)) / eps
    return p, dp


@njit(**KERNEL)
def staircase_class_force(xi, k, m):
    """φ and φ' of the staircase in basin k (:meth:`StaircaseLaw._class_force`)."""
    c = m.st_class[k]
    S, dS = _sawtooth((xi - c[0]) / c[5], m.st_a, m.st_eps)
    if xi < c[3]:
        W, dW = _step(xi, c[1], 0.0, c[3], 1.0)
    else:
        W, dW = _step(xi, c[4], 1.0, c[2], 0.0)
    h = m.st_hard
    g = h * (xi - c[0]) + (1.0 - h) * c[5] * S
    return c[6] * g * W, c[6] * ((h + (1.0 - h) * dS) * W + g * dW)


@njit(**KERNEL, inline="always")
def staircase_bond(j, k, m):
    """Is pair (j, k) a staircase bond: its rest vector has an x component (core.forcelaw.staircase_pairs)."""
    return abs(m.rest[j, 0] - m.rest[k, 0]) > 0.5 / m.inv_spacing


@njit(**KERNEL)
def staircase_basin(xi, m):
    """The staircase basin that holds ξ, or -1 (the paper's law applies there)."""
    for k in range(m.st_n):
        if m.st_class[k, 1] < xi < m.st_class[k, 2]:
            return k
    return -1


_GAUSS_X = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526])
_GAUSS_W = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538])


@njit(**KERNEL)
def _staircase_potential(xi, u_paper, m):
    """Exact dimensionless potential of the staircase law (:meth:`StaircaseLaw.u`).

    Inside basin k: ``u(upper) - J(b_i) - ∫_ξ^{b_i+1} φ`` by 4-point Gauss–Legendre over the
    one polynomial piece (exact); elsewhere the paper's ``u`` plus the offsets of the basins above.
    """
    k = staircase_basin(xi, m)
    if k < 0:
        u = u_paper
        for kk in range(m.st_n):
            if xi <= m.st_class[kk, 1]:
                u += m.st_delta[kk]
        return u
    nb = m.st_nb[k]
    b = m.st_bp[k]
    i = np.searchsorted(b[:nb], xi, side="right") - 1
    i = min(max(i, 0), nb - 2)
    x1 = b[i + 1]
    half = 0.5 * (x1 - xi)
    mid = 0.5 * (x1 + xi)
    s = 0.0
    for g in range(4):
        f, _ = staircase_class_force(mid + half * _GAUSS_X[g], k, m)
        s += _GAUSS_W[g] * f
    return m.st_class[k, 7] - (m.st_J[k, i + 1] + half * s)


@njit(**KERNEL)
def _pair_forces(pairs, m, with_energy):
    """Accumulate the pair forces of eq. (3) into the force columns of ``m.state``.

    ``F = A0 l² (ξ-1)^p Π(ξ-α_i) S(ξ) + f ẋ`` (F > 0 attraction) along the line of centres:
    ``F_j = -F u``, ``F_k = +F u``, ``u = (r_j - r_k)/x``. Returns (U_pair, D_pair_rate).

    Work in batches of BATCH list entries, in three passes (a plain one-pass scalar loop
    measured ≈10.5 ns per list entry on the development machine, this ≈7.5):
    1. gather + compaction (scalar, branch-free): r² of every entry; r² and the state-row
       offsets of j and k are kept for the pairs inside the cutoff only (the reference gives
       exactly zero beyond it: S = 0 and no damping). NaN distances are kept: they propagate.
    2. the positional law (vectorised by LLVM: contiguous batch arrays, no branches, one
       pass per root of the product) — the product form and STEP of the reference.
    3. damping ``f ẋ`` and scatter (scalar); d = r_j - r_k is recomputed here (cheaper than
       storing it for every entry in pass 1) and j's force is accumulated in registers over
       its run of entries (the list is sorted by j).
    State rows are addressed through unsigned offsets (no negative-index wraparound code).
    """
    W = m.state.reshape(m.state.size)  # view: row i at 9 i
    br2 = m.pbuf[0]   # r² (pass 1), then ξ (pass 2)
    binv = m.pbuf[1]  # 1/x
    bF = m.pbuf[2]    # positional force
    bfd = m.pbuf[3]   # damping coefficient: f inside the cutoff, else 0
    bt = m.pbuf[4]    # t = ξ - c (energy only)
    bu = m.pbuf[5]    # u(ξ) (energy only)
    bjb = m.ibuf[0]   # row offset of j in W
    bkb = m.ibuf[1]   # row offset of k in W
    roots = m.roots
    nr = roots.shape[0]  # ≥ 7
    r_first = roots[0]
    r_last = roots[nr - 1]
    inv_l = m.inv_spacing
    xi_s = m.xi_s
    xi_R = m.xi_R
    w = xi_R - xi_s
    pot_c = m.pot_c
    pot_inner = m.pot_inner
    pot_outer = m.pot_outer
    n_pot = pot_inner.shape[0]
    cutoff = m.cutoff
    cut2 = cutoff * cutoff
    fs = m.force_scale
    f = m.f
    f_step = m.f_step
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    u3 = np.uint64(3)
    u4 = np.uint64(4)
    u5 = np.uint64(5)
    u6 = np.uint64(6)
    u7 = np.uint64(7)
    u8 = np.uint64(8)
    u9 = np.uint64(9)
    U = 0.0
    D = 0.0
    P = pairs.shape[0]
    jl = -1                 # j whose position is cached (pass 1)
    jbl = np.uint64(0)
    pjx = 0.0
    pjy = 0.0
    pjz = 0.0
    run = False             # a j-run is open (pass 3)
    bj = np.uint64(0)
    ax = 0.0
    ay = 0.0
    az = 0.0
    qjx = 0.0
    qjy = 0.0
    qjz = 0.0
    vjx = 0.0
    vjy = 0.0
    vjz = 0.0
    for start in range(0, P, BATCH):
        stop = min(start + BATCH, P)
        # ---- pass 1: distances, keep the pairs inside the cutoff (branch-free compaction)
        n = 0
        for p in range(start, stop):
            j = pairs[p, 0]
            if j != jl:
                jl = j
                jbl = _row(j)
                pjx = W[jbl]
                pjy = W[jbl + u1]
                pjz = W[jbl + u2]
            kb = _row(pairs[p, 1])
            dx = pjx - W[kb]
            dy = pjy - W[kb + u1]
            dz = pjz - W[kb + u2]
            r2 = dx * dx + dy * dy + dz * dz
            br2[n] = r2
            bjb[n] = jbl
            bkb[n] = kb
            n += 0 if r2 >= cut2 else 1
        # ---- pass 2: positional force of eq. (3), vectorised over the batch
        for i in range(n):
            x = math.sqrt(br2[i])
            binv[i] = 1.0 / x
            bfd[i] = f if x < cutoff else 0.0  # damping only where the pair interacts (× S below for "step")
            xi = x * inv_l
            br2[i] = xi
            bF[i] = xi - r_first
        for r in range(1, nr - 1):  # (ξ-1)^p Π(ξ-α_i): product form, in the reference's order
            a = roots[r]
            for i in range(n):
                bF[i] *= br2[i] - a
        for i in range(n):  # last root, × STEP(ξ, R s, 1, R, 0) (d clipped to [0, 1] like Adams STEP)
            xi = br2[i]
            d = min(max((xi - xi_s) / w, 0.0), 1.0)
            env = 1.0 - d * d * (3.0 - 2.0 * d)
            bF[i] = fs * ((bF[i] * (xi - r_last)) * env)
            # damping weight: 1 (literal f) or the same envelope (f_step = 1), branch-free
            bfd[i] *= 1.0 - f_step * (1.0 - env)
        if m.st_n > 0:  # staircase law: the shear-carrying basins (scalar pass, only for that law)
            for i in range(n):
                k = staircase_basin(br2[i], m)
                if k >= 0 and staircase_bond(bjb[i] // u9, bkb[i] // u9, m):
                    ph, _ = staircase_class_force(br2[i], k, m)
                    bF[i] = fs * ph
        if with_energy:
            # u(ξ): Horner over the padded coefficients of the piece of each pair, one
            # vectorised pass per coefficient (a scalar Horner per pair is latency-bound)
            for i in range(n):
                bt[i] = br2[i] - pot_c
                bu[i] = 0.0
            for c in range(n_pot - 1, -1, -1):
                ci = pot_inner[c]
                co = pot_outer[c]
                for i in range(n):
                    bu[i] = bu[i] * bt[i] + (ci if br2[i] < xi_s else co)
            if m.st_n > 0:
                for i in range(n):
                    if staircase_bond(bjb[i] // u9, bkb[i] // u9, m):
                        bu[i] = _staircase_potential(br2[i], bu[i], m)
            for i in range(n):
                U += bu[i] if br2[i] < xi_R else 0.0
        # ---- pass 3: damping f ẋ, scatter F_j = -F u, F_k = +F u
        for i in range(n):
            jb = bjb[i]
            if jb != bj or not run:
                if run:
                    W[bj + u6] += ax
                    W[bj + u7] += ay
                    W[bj + u8] += az
                run = True
                bj = jb
                ax = 0.0
                ay = 0.0
                az = 0.0
                qjx = W[jb]
                qjy = W[jb + u1]
                qjz = W[jb + u2]
                vjx = W[jb + u3]
                vjy = W[jb + u4]
                vjz = W[jb + u5]
            kb = bkb[i]
            # recomputing d here is cheaper than storing it for every entry in pass 1
            dx = qjx - W[kb]
            dy = qjy - W[kb + u1]
            dz = qjz - W[kb + u2]
            inv_x = binv[i]
            xdot = (dx * (vjx - W[kb + u3]) + dy * (vjy - W[kb + u4]) + dz * (vjz - W[kb + u5])) * inv_x
            fd = bfd[i]
            F = bF[i] + fd * xdot
            D += fd * xdot * xdot
            Fi = F * inv_x
            fx = Fi * dx
            fy = Fi * dy
            fz = Fi * dz
            ax -= fx
            ay -= fy
            az -= fz
            W[kb + u6] += fx
            W[kb + u7] += fy
            W[kb + u8] += fz
    if run:
        W[bj + u6] += ax
        W[bj + u7] += ay
        W[bj + u8] += az
    return U * m.energy_scale, D


# =============================================================================================
# slider law (core.slider): a rate-independent slip λ in every shear-carrying bond
# =============================================================================================
@njit(**KERNEL)
def paper_phi(xi, m):
    """φ(ξ) and φ'(ξ) of paper eq. (3) (product form × STEP envelope), 0 beyond the cutoff."""
    if xi >= m.xi_R:
        return 0.0, 0.0
    roots = m.roots
    poly = 1.0
    dpoly = 0.0
    for i in range(roots.shape[0]):
        di = xi - roots[i]
        dpoly = dpoly * di + poly
        poly *= di
    S, dS = envelope(xi, m.xi_s, m.xi_R)
    return poly * S, dpoly * S + poly * dS


@njit(**KERNEL)
def _paper_u(xi, m):
    """Exact dimensionless potential u(ξ) of eq. (3) (the pair kernel's Horner pieces), 0 beyond R."""
    if xi >= m.xi_R:
        return 0.0
    coef = m.pot_inner if xi < m.xi_s else m.pot_outer
    t = xi - m.pot_c
    u = 0.0
    for c in range(coef.shape[0] - 1, -1, -1):
        u = u * t + coef[c]
    return u


@njit(**KERNEL)
def _slip_solve(xi0, lam0, xi1, d, ey, n):
    """λ₁ and dλ₁/dξ₁ of the implicit midpoint rule over a step (:func:`macromol.core.slider.slip_update`)."""
    delta = xi1 - xi0
    e0 = 0.5 * (xi0 + xi1) - d - lam0
    if delta * e0 <= 0.0:
        return lam0, 0.0
    lo = min(lam0, lam0 + 2.0 * e0)
    hi = max(lam0, lam0 + 2.0 * e0)
    lam = lam0
    for _ in range(60):
        e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
        g = lam - lam0
        dg = 1.0
        if delta * e > 0.0:
            g -= delta * abs(e / ey) ** n
            dg += 0.5 * n * abs(delta) * abs(e) ** (n - 1.0) / ey**n
        if g < 0.0:
            lo = lam
        elif g > 0.0:
            hi = lam
        new = lam - g / dg
        if not (lo < new < hi):
            new = 0.5 * (lo + hi)
        if abs(new - lam) <= 1e-15 * max(1.0, abs(lam)):
            lam = new
            break
        lam = new
    e = 0.5 * (xi0 + xi1) - d - 0.5 * (lam0 + lam)
    if delta * e <= 0.0:
        return lam, 0.0
    phi_e = n * abs(delta) * abs(e) ** (n - 1.0) / ey**n
    phi_d = abs(e / ey) ** n
    return lam, (phi_d + 0.5 * phi_e) / (1.0 + 0.5 * phi_e)


@njit(**KERNEL, inline="always")
def bond_geometry(m, b):
    """Unit vector u (j − k), length ξ (units of l) and stretch rate ξ̇ of slider bond b (from m.state)."""
    st = m.state
    j = m.sl_pairs[b, 0]
    k = m.sl_pairs[b, 1]
    dx = st[j, 0] - st[k, 0]
    dy = st[j, 1] - st[k, 1]
    dz = st[j, 2] - st[k, 2]
    x = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_x = 1.0 / x
    u0 = dx * inv_x
    u1 = dy * inv_x
    u2 = dz * inv_x
    xdot = u0 * (st[j, 3] - st[k, 3]) + u1 * (st[j, 4] - st[k, 4]) + u2 * (st[j, 5] - st[k, 5])
    return j, k, u0, u1, u2, x, x * m.inv_spacing, xdot * m.inv_spacing


@njit(**KERNEL)
def bond_lambda(m, b, xi):
    """λ of bond b at length ξ: the caller's (ODE back ends) or the step's midpoint rule, and dλ/dξ."""
    if m.sl_ode[0] == 1:
        return m.sl_lam1[b], 0.0
    return _slip_solve(m.sl_xi0[b], m.sl_lam0[b], xi, m.sl_d[b], m.sl_ey[b], m.sl_exp)


@njit(**KERNEL)
def _slider_forces(m, with_energy):
    """Add the sliders' forces ΔF = (1 − η) A0 l² [φ(ξ − λ) − φ(ξ)] to the force columns of m.state.

    (The pair kernel already applied A0 l² φ(ξ) to every pair, bonds included.) Fills
    ``sl_xi1``, ``sl_lam1``, ``sl_dlam`` and the flow-rule rate ``sl_rate`` (core.slider);
    returns (ΔU_pair [J], slip dissipation rate [W]).
    """
    st = m.state
    w = 1.0 - m.sl_eta
    U = 0.0
    D = 0.0
    for b in range(m.sl_n):
        j, k, u0, u1, u2, x, xi, xi_dot = bond_geometry(m, b)
        lam, dlam = bond_lambda(m, b, xi)
        m.sl_xi1[b] = xi
        m.sl_lam1[b] = lam
        m.sl_dlam[b] = dlam
        e = xi - m.sl_d[b] - lam
        rate = xi_dot * abs(e / m.sl_ey[b]) ** m.sl_exp if xi_dot * e > 0.0 else 0.0
        m.sl_rate[b] = rate
        ph_e, _ = paper_phi(xi - lam, m)
        ph, _ = paper_phi(xi, m)
        F = w * m.force_scale * (ph_e - ph)
        if m.sl_ode[0] == 1:
            # ODE back ends integrate this rate; time-stepping ones add the step's exact
            # increment at commit instead (slider_commit: the velocity-based rate of a large
            # quasi-static step is not the slip the step made)
            D += w * m.force_scale * ph_e * rate / m.inv_spacing
        if with_energy:
            U += w * m.energy_scale * (_paper_u(xi - lam, m) - _paper_u(xi, m))
        st[j, 6] -= F * u0
        st[j, 7] -= F * u1
        st[j, 8] -= F * u2
        st[k, 6] += F * u0
        st[k, 7] += F * u1
        st[k, 8] += F * u2
    return U, D


@njit(**KERNEL)
def slider_commit(m):
    """Accept the last evaluation's (ξ₁, λ₁) as the history of the next step (after an accepted step).

    Returns the energy the step's slip dissipated [J], by the midpoint rule the update itself
    uses: ``Σ (1 − η) A0 l² φ(ξ̄ − λ̄) (λ₁ − λ₀) l`` — the time-stepping back ends add it to
    the pair dissipation (their force kernels leave the slip's rate out of D_pair).
    """
    w = 1.0 - m.sl_eta
    D = 0.0
    for b in range(m.sl_n):
        dl = m.sl_lam1[b] - m.sl_lam0[b]
        if dl != 0.0:
            ph, _ = paper_phi(0.5 * (m.sl_xi0[b] + m.sl_xi1[b] - m.sl_lam0[b] - m.sl_lam1[b]), m)
            D += w * m.force_scale * ph * dl / m.inv_spacing
        m.sl_xi0[b] = m.sl_xi1[b]
        m.sl_lam0[b] = m.sl_lam1[b]
    return D


@njit(**KERNEL)
def slider_reset(q, theta_R, m, lam):
    """Set the history to λ = ``lam`` at the bond lengths of state q (a run's start)."""
    fill_positions(q, theta_R, m)
    st = m.state
    for b in range(m.sl_n):
        j = m.sl_pairs[b, 0]
        k = m.sl_pairs[b, 1]
        dx = st[j, 0] - st[k, 0]
        dy = st[j, 1] - st[k, 1]
        dz = st[j, 2] - st[k, 2]
        xi = math.sqrt(dx * dx + dy * dy + dz * dz) * m.inv_spacing
        m.sl_xi0[b] = xi
        m.sl_xi1[b] = xi
        m.sl_lam0[b] = lam[b]
        m.sl_lam1[b] = lam[b]
        m.sl_dlam[b] = 0.0
        m.sl_rate[b] = 0.0


# =============================================================================================
# grip contact (DESIGN: Adams IMPACT normal force, regularised Coulomb friction)
# =============================================================================================
@njit(**KERNEL, inline="always")
def friction_phi(s, mu, vs):
    """φ(s) = μ(s)/s of the regularised friction (smooth at s = 0) and s φ'(s)."""
    if s < vs:
        d = s / vs
        return mu * (3.0 * d - 2.0 * d * d) / vs, mu * (3.0 * d - 4.0 * d * d) / vs
    return mu / s, -mu / s


# ---- elastic-stick friction (core.stick) --------------------------------------------------
STICK_MIN_PENETRATION = 1e-150  # core.stick.MIN_PENETRATION: below it the stick state counts as open

@njit(**KERNEL, inline="always")
def _stick_residual(x1a, x1b, x0a, x0b, dua, dub, dbar, rho, cy, n, em1):
    """G(ξ₁) of the midpoint rule (core.stick._midpoint_residual) and its parts."""
    xa = 0.5 * (x0a + x1a)
    xb = 0.5 * (x0b + x1b)
    y = cy * dbar
    s2 = xa * xa + xb * xb
    a = dua * xa + dub * xb
    w = s2 / (y * y)  # in ratios to y: no under- or overflow of yⁿ at small δ
    b_slip = a / (y * y) * w ** (0.5 * n - 1.0) if a > 0.0 else 0.0
    b_rel = -rho * w ** (0.5 * n) if rho < 0.0 else 0.0
    b_st = em1 * rho if rho > 0.0 else 0.0
    B = b_slip + b_rel + b_st
    return x1a - x0a - dua + B * xa, x1b - x0b - dub + B * xb, xa, xb, B, b_slip, b_rel, a, s2, y


@njit(**KERNEL, inline="always")
def _stick_dG(xa, xb, B, a, s2, y, dua, dub, rho, n):
    """∂G/∂ξ₁ = I + ½ (B̄ I + ξ̄ ⊗ ∇B̄), as (J00, J01, J10, J11)."""
    ga = 0.0
    gb = 0.0
    y2 = y * y
    w = s2 / y2
    if a > 0.0:
        sm = w ** (0.5 * n - 1.0) / y2
        ga += dua * sm
        gb += dub * sm
        if s2 > 0.0:
            c = a * (n - 2.0) * w ** (0.5 * n - 2.0) / (y2 * y2)
            ga += c * xa
            gb += c * xb
    if rho < 0.0 and s2 > 0.0:
        c = -rho * n * w ** (0.5 * n - 1.0) / y2
        ga += c * xa
        gb += c * xb
    return 1.0 + 0.5 * (B + xa * ga), 0.5 * xa * gb, 0.5 * xb * ga, 1.0 + 0.5 * (B + xb * gb)


@njit(**KERNEL)
def _stick_update(x0a, x0b, u0a, u0b, d0, u1a, u1b, d1, kcoef, ex, cy, n):
    """ξ₁, ∂ξ₁/∂u₁ (row-major), ∂ξ₁/∂δ₁ and the step's dissipation (core.stick.stick_update)."""
    em1 = ex - 1.0
    if not d1 > STICK_MIN_PENETRATION:  # opened: reset, the stick energy k_t(δ₀)|ξ₀|²/2 released
        k0 = kcoef * d0**em1 if d0 > 0.0 else 0.0
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5 * k0 * (x0a * x0a + x0b * x0b)
    dua = u1a - u0a
    dub = u1b - u0b
    f = 1.0
    dfd = 0.0
    if not d0 > STICK_MIN_PENETRATION:  # closes inside the step: from ξ = 0 at δ = 0
        f = d1 / (d1 - d0)
        dfd = -d0 / ((d1 - d0) * (d1 - d0))
        x0a = 0.0
        x0b = 0.0
        d0 = 0.0
    sa = f * dua
    sb = f * dub
    dbar = 0.5 * (d0 + d1)
    rho = (d1 - d0) / dbar
    xa1 = x0a + sa
    xb1 = x0b + sb
    y1 = cy * d1
    s_trial = math.sqrt(xa1 * xa1 + xb1 * xb1)
    if s_trial > y1:  # start no farther than the cap ((|ξ̄|/ȳ)ⁿ would overflow far beyond it)
        xa1 *= y1 / s_trial
        xb1 *= y1 / s_trial
    for _ in range(50):
        Ga, Gb, xa, xb, B, b_slip, b_rel, a, s2, y = _stick_residual(xa1, xb1, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
        J00, J01, J10, J11 = _stick_dG(xa, xb, B, a, s2, y, sa, sb, rho, n)
        det = J00 * J11 - J01 * J10
        sta = (J11 * Ga - J01 * Gb) / det
        stb = (-J10 * Ga + J00 * Gb) / det
        scale = max(math.sqrt(s2), y, math.sqrt(sa * sa + sb * sb), 1e-300)
        g0 = math.sqrt(Ga * Ga + Gb * Gb)
        t = 1.0
        found = False
        for _ in range(40):
            ta = xa1 - t * sta
            tb = xb1 - t * stb
            Ha, Hb, _, _, _, _, _, _, _, _ = _stick_residual(ta, tb, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
            gt = math.sqrt(Ha * Ha + Hb * Hb)
            if math.isfinite(gt) and gt < g0:
                found = True
                break
            t *= 0.5
        if not found:
            break  # no descent left: at the root to round-off
        xa1 = ta
        xb1 = tb
        if math.sqrt(sta * sta + stb * stb) * t <= 1e-14 * scale:
            break
    Ga, Gb, xa, xb, B, b_slip, b_rel, a, s2, y = _stick_residual(xa1, xb1, x0a, x0b, sa, sb, dbar, rho, cy, n, em1)
    J00, J01, J10, J11 = _stick_dG(xa, xb, B, a, s2, y, sa, sb, rho, n)
    det = J00 * J11 - J01 * J10
    # ∂G/∂Δu = −I + [a > 0] ξ̄ ξ̄ᵀ |ξ̄|^(n−2)/yⁿ
    c = (s2 / (y * y)) ** (0.5 * n - 1.0) / (y * y) if a > 0.0 else 0.0
    H00 = -1.0 + c * xa * xa
    H01 = c * xa * xb
    H10 = c * xb * xa
    H11 = -1.0 + c * xb * xb
    # ∂ξ₁/∂Δu_s = −J⁻¹ H
    D00 = -(J11 * H00 - J01 * H10) / det
    D01 = -(J11 * H01 - J01 * H11) / det
    D10 = -(-J10 * H00 + J00 * H10) / det
    D11 = -(-J10 * H01 + J00 * H11) / det
    drho = 4.0 * d0 / ((d0 + d1) * (d0 + d1))
    dB = -0.5 * n * (b_slip + b_rel) / dbar
    if rho < 0.0:
        dB -= drho * (s2 / (y * y)) ** (0.5 * n)
    if rho > 0.0:
        dB += em1 * drho
    Pa = dB * xa
    Pb = dB * xb
    Dda = -(J11 * Pa - J01 * Pb) / det + D00 * dfd * dua + D01 * dfd * dub
    Ddb = -(-J10 * Pa + J00 * Pb) / det + D10 * dfd * dua + D11 * dfd * dub
    D00 *= f
    D01 *= f
    D10 *= f
    D11 *= f
    k0 = kcoef * d0**em1 if d0 > 0.0 else 0.0
    k1 = kcoef * d1**em1
    kbar = kcoef * dbar**em1
    diss = kbar * s2 * (b_slip + b_rel) + 0.5 * abs(k1 - k0) * s2
    # back to the cap radially where the step overshot it (core.stick.stick_update)
    s1 = math.sqrt(xa1 * xa1 + xb1 * xb1)
    if s1 > y1:
        diss += 0.5 * k1 * (s1 * s1 - y1 * y1)
        na = xa1 / s1
        nb = xb1 / s1
        r = y1 / s1
        P00 = r * (1.0 - na * na)
        P01 = -r * na * nb
        P11 = r * (1.0 - nb * nb)
        E00 = P00 * D00 + P01 * D10
        E01 = P00 * D01 + P01 * D11
        E10 = P01 * D00 + P11 * D10
        E11 = P01 * D01 + P11 * D11
        D00, D01, D10, D11 = E00, E01, E10, E11
        Fa = P00 * Dda + P01 * Ddb + na * cy
        Fb = P01 * Dda + P11 * Ddb + nb * cy
        Dda, Ddb = Fa, Fb
        xa1 = na * y1
        xb1 = nb * y1
    return xa1, xb1, D00, D01, D10, D11, Dda, Ddb, diss


@njit(**KERNEL, inline="always")
def _stick_rate(xa, xb, uda, udb, delta, ddot, cy, n, em1):
    """ξ̇ and D_t of the flow rule at δ > 0 (core.stick.stick_rate), without k_t in D: (ξ̇a, ξ̇b, D/k_t)."""
    if not delta > STICK_MIN_PENETRATION:
        return 0.0, 0.0, 0.0
    y = cy * delta
    s2 = xa * xa + xb * xb
    a = uda * xa + udb * xb
    r = ddot / delta
    w = s2 / (y * y)
    b_slip = a / (y * y) * w ** (0.5 * n - 1.0) if a > 0.0 else 0.0
    b_rel = -r * w ** (0.5 * n) if r < 0.0 else 0.0
    b_st = em1 * r if r > 0.0 else 0.0
    B = b_slip + b_rel + b_st
    return uda - B * xa, udb - B * xb, s2 * (b_slip + b_rel + 0.5 * em1 * abs(r))


@njit(**KERNEL)
def stick_commit(m):
    """Accept the last evaluation's (q₁, δ₁, ξ₁) as the stick history of the next step; returns the
    energy the step's stick–slip dissipated [J] (the time-stepping back ends add it to D_friction:
    their force kernels leave the stick's rate out of it)."""
    D = 0.0
    for c in range(m.c_particle.shape[0]):
        D += m.fr_diss[c]
        m.fr_diss[c] = 0.0
        for a in range(3):
            m.fr_q0[c, a] = m.fr_q1[c, a]
        m.fr_d0[c] = m.fr_d1[c]
        m.fr_xi0[c, 0] = m.fr_xi1[c, 0]
        m.fr_xi0[c, 1] = m.fr_xi1[c, 1]
    return D


@njit(**KERNEL)
def stick_reset(q, theta_R, m, xi):
    """Set the stick history to ξ = ``xi`` (M, 2) at the grip-frame positions of state q (a run's start)."""
    fill_positions(q, theta_R, m)
    st = m.state
    theta_L = q[3 * m.n_free] if m.has_rotor else 0.0
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        th = theta_L if m.c_grip[c] == 0 else theta_R
        ca = math.cos(th)
        sa = math.sin(th)
        qx = st[i, 0]
        qy = ca * st[i, 1] + sa * st[i, 2]
        qz = -sa * st[i, 1] + ca * st[i, 2]
        m.fr_q0[c, 0] = qx
        m.fr_q0[c, 1] = qy
        m.fr_q0[c, 2] = qz
        m.fr_d0[c] = m.c_normal[c, 0] * qx + m.c_normal[c, 1] * qy + m.c_normal[c, 2] * qz + m.c_radius - m.c_offset[c]
        for a in range(3):
            m.fr_q1[c, a] = m.fr_q0[c, a]
        m.fr_d1[c] = m.fr_d0[c]
        m.fr_xi0[c, 0] = xi[c, 0]
        m.fr_xi0[c, 1] = xi[c, 1]
        m.fr_xi1[c, 0] = xi[c, 0]
        m.fr_xi1[c, 1] = xi[c, 1]
        m.fr_diss[c] = 0.0


@njit(**KERNEL, inline="always")
def stick_at(m, c, qx, qy, qz, delta):
    """ξ₁ of contact c at grip-frame position q and penetration δ > 0 in step mode: from the
    committed history by the midpoint rule; stores ξ₁, its tangent and the step dissipation."""
    T = m.fr_T[c]
    u1a = T[0, 0] * qx + T[0, 1] * qy + T[0, 2] * qz
    u1b = T[1, 0] * qx + T[1, 1] * qy + T[1, 2] * qz
    u0a = T[0, 0] * m.fr_q0[c, 0] + T[0, 1] * m.fr_q0[c, 1] + T[0, 2] * m.fr_q0[c, 2]
    u0b = T[1, 0] * m.fr_q0[c, 0] + T[1, 1] * m.fr_q0[c, 1] + T[1, 2] * m.fr_q0[c, 2]
    xa, xb, D00, D01, D10, D11, Dda, Ddb, diss = _stick_update(
        m.fr_xi0[c, 0], m.fr_xi0[c, 1], u0a, u0b, m.fr_d0[c], u1a, u1b, delta, m.fr_kcoef, m.c_exp, m.fr_cy, m.fr_n)
    m.fr_q1[c, 0] = qx
    m.fr_q1[c, 1] = qy
    m.fr_q1[c, 2] = qz
    m.fr_d1[c] = delta
    m.fr_xi1[c, 0] = xa
    m.fr_xi1[c, 1] = xb
    m.fr_dxu[c, 0] = D00
    m.fr_dxu[c, 1] = D01
    m.fr_dxu[c, 2] = D10
    m.fr_dxu[c, 3] = D11
    m.fr_dxd[c, 0] = Dda
    m.fr_dxd[c, 1] = Ddb
    m.fr_diss[c] = diss
    return xa, xb


@njit(**KERNEL)
def contact_forces(theta_L, omega_L, theta_R, omega_R, m, aux, with_energy):
    """Contact forces into ``m.state``; grip torques, energy and dissipation rates into aux.

    Face ``e·p = w`` with ``e = R(θ) e'``; ``δ = e·p + r - w``; ``Fn = max(0, k δ^e +
    STEP(δ, 0, 0, d, c) δ̇)`` for δ > 0; friction ``F_T = -Fn φ(|v_t|) v_t`` with the slip
    velocity taken at the particle centre relative to the turning face; torque on the grip
    about x ``T = -F·(x̂ × p)``. Mirrors :func:`macromol.core.contact.contact_forces`.
    """
    st = m.state
    k = m.c_k
    ex = m.c_exp
    cmax = m.c_damp
    dd = m.c_depth
    mu = m.c_mu
    vs = m.c_vs
    rad = m.c_radius
    # one cos/sin per grip, not per contact (same values as the reference's per-row cos)
    cL = math.cos(theta_L)
    sL = math.sin(theta_L)
    cR = math.cos(theta_R)
    sR = math.sin(theta_R)
    TL = 0.0
    TR = 0.0
    Uc = 0.0
    Dn = 0.0
    Df = 0.0
    stick = m.fr_on == 1
    ode = m.fr_ode[0] == 1
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        if m.c_grip[c] == 0:
            ca, sa, om = cL, sL, omega_L
        else:
            ca, sa, om = cR, sR, omega_R
        nx = m.c_normal[c, 0]
        ny = m.c_normal[c, 1]
        nz = m.c_normal[c, 2]
        ex_ = nx
        ey_ = ca * ny - sa * nz
        ez_ = sa * ny + ca * nz
        px = st[i, 0]
        py = st[i, 1]
        pz = st[i, 2]
        delta = ex_ * px + ey_ * py + ez_ * pz + rad - m.c_offset[c]
        qx = 0.0
        qy = 0.0
        qz = 0.0
        if stick:
            # the particle in the grip frame, q = R(θ)ᵀ p: where the stick history lives
            qx = px
            qy = ca * py + sa * pz
            qz = -sa * py + ca * pz
            m.fr_q1[c, 0] = qx
            m.fr_q1[c, 1] = qy
            m.fr_q1[c, 2] = qz
            m.fr_d1[c] = delta
            if not delta > 0.0:
                m.fr_rate[c, 0] = 0.0
                m.fr_rate[c, 1] = 0.0
                if not ode:  # the step opened (or kept open) the contact: reset the history
                    k0 = m.fr_kcoef * m.fr_d0[c] ** (ex - 1.0) if m.fr_d0[c] > 0.0 else 0.0
                    m.fr_diss[c] = 0.5 * k0 * (m.fr_xi0[c, 0] ** 2 + m.fr_xi0[c, 1] ** 2)
                    m.fr_xi1[c, 0] = 0.0
                    m.fr_xi1[c, 1] = 0.0
                    for a in range(4):
                        m.fr_dxu[c, a] = 0.0
                    m.fr_dxd[c, 0] = 0.0
                    m.fr_dxd[c, 1] = 0.0
        if not delta > 0.0:
            continue  # inactive: zero force, torque, energy and rates in the reference
        # g = x̂ × p, v_rel = v - ω g
        gy = -pz
        gz = py
        vrx = st[i, 3]
        vry = st[i, 4] - om * gy
        vrz = st[i, 5] - om * gz
        ddot = ex_ * vrx + ey_ * vry + ez_ * vrz
        elastic = k * delta**ex
        D = min(delta / dd, 1.0)
        c_eff = cmax * D * D * (3.0 - 2.0 * D)  # STEP(δ, 0, 0, d, c)
        raw = elastic + c_eff * ddot
        Fn = raw if raw > 0.0 else 0.0  # never attractive
        vtx = vrx - ddot * ex_
        vty = vry - ddot * ey_
        vtz = vrz - ddot * ez_
        s = math.sqrt(vtx * vtx + vty * vty + vtz * vtz)
        phi, _ = friction_phi(s, mu, vs)
        Ft = Fn * phi
        Fx = -Fn * ex_ - Ft * vtx
        Fy = -Fn * ey_ - Ft * vty
        Fz = -Fn * ez_ - Ft * vtz
        if stick:  # the stick spring, F_t = −k_t(δ) R Tᵀ ξ (core.stick)
            Tb = m.fr_T[c]
            kt = m.fr_kcoef * delta ** (ex - 1.0)
            if ode:
                xa = m.fr_xi1[c, 0]
                xb = m.fr_xi1[c, 1]
                qdx = vrx
                qdy = ca * vry + sa * vrz
                qdz = -sa * vry + ca * vrz
                uda = Tb[0, 0] * qdx + Tb[0, 1] * qdy + Tb[0, 2] * qdz
                udb = Tb[1, 0] * qdx + Tb[1, 1] * qdy + Tb[1, 2] * qdz
                ra, rb, dk = _stick_rate(xa, xb, uda, udb, delta, ddot, m.fr_cy, m.fr_n, ex - 1.0)
                m.fr_rate[c, 0] = ra
                m.fr_rate[c, 1] = rb
                Df += kt * dk
            else:
                xa, xb = stick_at(m, c, qx, qy, qz, delta)
            fgx = -kt * (xa * Tb[0, 0] + xb * Tb[1, 0])
            fgy = -kt * (xa * Tb[0, 1] + xb * Tb[1, 1])
            fgz = -kt * (xa * Tb[0, 2] + xb * Tb[1, 2])
            Fx += fgx
            Fy += ca * fgy - sa * fgz
            Fz += sa * fgy + ca * fgz
            if with_energy:
                Uc += 0.5 * kt * (xa * xa + xb * xb)
        st[i, 6] += Fx
        st[i, 7] += Fy
        st[i, 8] += Fz
        T = -(Fy * gy + Fz * gz)
        if m.c_grip[c] == 0:
            TL += T
        else:
            TR += T
        if with_energy:
            Uc += k * delta ** (ex + 1.0) / (ex + 1.0)
        Dn += (Fn - elastic) * ddot
        Df += Ft * s * s
    aux[AUX_CONTACT_TORQUE_LEFT] = TL
    aux[AUX_CONTACT_TORQUE_RIGHT] = TR
    aux[AUX_U_CONTACT] = Uc
    aux[AUX_D_CONTACT] = Dn
    aux[AUX_D_FRICTION] = Df


# =============================================================================================
# generalised force, paper eq. (2)
# =============================================================================================
@njit(**KERNEL)
def generalized_force(q, v, theta_R, omega_R, m, pairs, Q_out, aux_out, with_energy=True):
    """Generalised force Q of paper eq. (2) and the aux vector at (q, v, θ_R, ω_R).

    ``m_j r̈_j = Σ_k F_jk (eq. 3) + F_j,contact (+ m_j g)`` for the free particles and, with
    socket grips, ``J θ̈_L = T_contact,left − k θ_L − c θ̇_L``. Glued grips: the curve torque
    is the reaction ``Σ (p × F)_x`` of the left glued layers, the drive torque minus that of
    the right ones. ``pairs`` must hold every pair closer than the cutoff, sorted by j for
    speed (any order is correct), with valid indices 0 ≤ j, k < N (not checked).
    """
    fill_state(q, v, theta_R, omega_R, m)
    aux_out[:] = 0.0
    st = m.state
    U_pair, D_pair = _pair_forces(pairs, m, with_energy)
    if m.sl_n > 0:  # slider law: the bonds' slip (core.slider)
        dU, dD = _slider_forces(m, with_energy)
        U_pair += dU
        D_pair += dD
    aux_out[AUX_D_PAIR] = D_pair
    rd = 3 * m.n_free
    theta_L = 0.0
    omega_L = 0.0
    if m.has_rotor:
        theta_L = q[rd]
        omega_L = v[rd]
    if m.c_particle.shape[0]:
        contact_forces(theta_L, omega_L, theta_R, omega_R, m, aux_out, with_energy)
    mass = m.mass
    g = m.gravity
    if g != 0.0:
        for i in range(st.shape[0]):
            st[i, 8] -= mass[i] * g
    free = m.free
    for s in range(free.shape[0]):
        p = free[s]
        Q_out[3 * s] = st[p, 6]
        Q_out[3 * s + 1] = st[p, 7]
        Q_out[3 * s + 2] = st[p, 8]
    KE = 0.0
    if m.has_rotor:
        element = m.rotor_k * theta_L + m.rotor_c * omega_L
        Q_out[rd] = aux_out[AUX_CONTACT_TORQUE_LEFT] - element
        torque = element
        drive_torque = -aux_out[AUX_CONTACT_TORQUE_RIGHT]
        aux_out[AUX_D_GRIP] = m.rotor_c * omega_L * omega_L
        if with_energy:
            aux_out[AUX_U_SPRING] = 0.5 * m.rotor_k * theta_L * theta_L
            KE += 0.5 * m.rotor_J * omega_L * omega_L
    else:
        # glued: reaction torques of the glued layers, (p × F)_x summed
        torque = 0.0
        for i in range(m.glued_left.shape[0]):
            p = m.glued_left[i]
            torque += st[p, 1] * st[p, 8] - st[p, 2] * st[p, 7]
        right = 0.0
        for i in range(m.glued_right.shape[0]):
            p = m.glued_right[i]
            right += st[p, 1] * st[p, 8] - st[p, 2] * st[p, 7]
        drive_torque = -right
        aux_out[AUX_CONTACT_TORQUE_LEFT] = torque
        aux_out[AUX_CONTACT_TORQUE_RIGHT] = -drive_torque
    aux_out[AUX_TORQUE] = torque
    aux_out[AUX_DRIVE_TORQUE] = drive_torque
    aux_out[AUX_DRIVEN_POWER] = drive_torque * omega_R
    if with_energy:
        aux_out[AUX_U_PAIR] = U_pair
        Ug = 0.0
        for s in range(free.shape[0]):
            p = free[s]
            mp = mass[p]
            KE += 0.5 * mp * (st[p, 3] * st[p, 3] + st[p, 4] * st[p, 4] + st[p, 5] * st[p, 5])
            Ug += mp * g * st[p, 2]
        aux_out[AUX_U_GRAVITY] = Ug
        aux_out[AUX_KE] = KE
