"""The compiled analytic Jacobian ∂Q/∂q, ∂Q/∂v (COO triplets and CSR data), as ``Model._jacobian``.

:func:`jacobian_size` depends on the pair list only; :func:`jacobian_triplets` fills COO
triplets, :func:`jacobian_csr_data` the data of a cached COO → CSR map
(:meth:`~macromol.backends.kernels.CompiledModel.jacobian_pattern`).
"""
from __future__ import annotations

import math

from numba import njit

from .arrays import KERNEL
from .forces import (bond_geometry, bond_lambda, envelope, fill_state, friction_phi, paper_phi, staircase_basin,
                     staircase_bond, staircase_class_force, stick_at)

__all__ = ['jacobian_size', 'jacobian_triplets', 'jacobian_csr_data']


# =============================================================================================
# analytic Jacobian ∂Q/∂q, ∂Q/∂v (COO triplets), as Model._jacobian
# =============================================================================================
@njit(**KERNEL)
def jacobian_size(m, pairs):
    """Number of COO triplets :func:`jacobian_triplets` writes (a function of the pair list).

    18 per pair of free particles (its two off-diagonal blocks), 9 per free particle (its
    diagonal block, all pairs and contacts summed in place), 6 per left-grip contact of a
    free particle and 1 for the rotor (socket grips).
    """
    slot = m.slot
    n = 9 * m.n_free
    for p in range(pairs.shape[0]):
        if slot[pairs[p, 0]] >= 0 and slot[pairs[p, 1]] >= 0:
            n += 18
    for b in range(m.sl_n):
        if slot[m.sl_pairs[b, 0]] >= 0 and slot[m.sl_pairs[b, 1]] >= 0:
            n += 18
    if m.has_rotor:
        n += 1
        for c in range(m.c_particle.shape[0]):
            if slot[m.c_particle[c]] >= 0 and m.c_grip[c] == 0:
                n += 6
    return n


@njit(**KERNEL, inline="always")
def _emit(rows, cols, index, vK, vC, t, r, c, kval, cval):
    """Write entry t: a COO triplet (empty ``index``), or, with the cached COO → CSR map,
    add it straight into the CSR data arrays vK, vC (no triplet arrays: half the memory
    traffic of the Jacobian)."""
    if index.shape[0] == 0:
        rows[t] = r
        cols[t] = c
        vK[t] = kval
        vC[t] = cval
    else:
        i = index[t]
        vK[i] += kval
        vC[i] += cval


@njit(**KERNEL, inline="always")
def _put_block(rows, cols, index, vK, vC, t, r0, c0, sign, B, Bv):
    for a in range(3):
        for b in range(3):
            _emit(rows, cols, index, vK, vC, t, r0 + a, c0 + b, sign * B[a, b], sign * Bv[a, b])
            t += 1
    return t


@njit(**KERNEL, inline="always")
def _add_block(dg, i, B, Bv):
    """Sum a 3×3 block pair (∂/∂q, ∂/∂v) into particle i's diagonal block (row of m.jdiag)."""
    for a in range(3):
        for b in range(3):
            dg[i, 3 * a + b] += B[a, b]
            dg[i, 9 + 3 * a + b] += Bv[a, b]


@njit(**KERNEL, inline="always")
def _place_pair_blocks(dg, rows, cols, index, vK, vC, t, j, k, sj, sk, B, Bv):
    """A central pair's blocks: B at (j, j) and (k, k), −B at (j, k) and (k, j), free particles only.

    The diagonal blocks are summed in place (one emitted block per particle, at the end): half
    the scattered writes of emitting (j, j) and (k, k) for every pair. Returns the next t.
    """
    if sj >= 0:
        _add_block(dg, j, B, Bv)
    if sk >= 0:
        _add_block(dg, k, B, Bv)
    if sj >= 0 and sk >= 0:
        t = _put_block(rows, cols, index, vK, vC, t, 3 * sj, 3 * sk, -1.0, B, Bv)
        t = _put_block(rows, cols, index, vK, vC, t, 3 * sk, 3 * sj, -1.0, B, Bv)
    return t


@njit(**KERNEL)
def jacobian_triplets(q, v, theta_R, omega_R, m, pairs, rows, cols, valsK, valsC):
    """COO triplets of K = ∂Q/∂q (valsK) and C = ∂Q/∂v (valsC) on one shared pattern.

    Pair blocks (eq. 3 differentiated): ``B = ∂F_j/∂r_j = -[u (k uᵀ + f wᵀ(I-uuᵀ)/x) +
    F (I-uuᵀ)/x]``, ``∂F_j/∂v_j = -f u uᵀ`` placed at (j,j), (k,k) with + and (j,k), (k,j)
    with −, free particles only; contact blocks ∂F/∂p, ∂F/∂v (DESIGN contact); rotor
    coupling ∂F/∂θ_L, ∂T/∂p and ``∂T/∂θ_L − k`` (eq. 2 rotor row). Duplicates are summed
    by the CSR conversion. Arrays of length :func:`jacobian_size`; returns the count written.
    """
    return _jacobian_fill(q, v, theta_R, omega_R, m, pairs, rows, cols, rows[:0], valsK, valsC)


@njit(**KERNEL)
def jacobian_csr_data(q, v, theta_R, omega_R, m, pairs, index, dataK, dataC):
    """The same entries summed straight into CSR data arrays through ``index`` (triplet t →
    CSR slot, from the pattern of :func:`jacobian_triplets` for this pair list)."""
    dataK[:] = 0.0
    dataC[:] = 0.0
    return _jacobian_fill(q, v, theta_R, omega_R, m, pairs, index[:0], index[:0], index, dataK, dataC)


@njit(**KERNEL)
def _jacobian_fill(q, v, theta_R, omega_R, m, pairs, rows, cols, index, valsK, valsC):
    """The Jacobian entries in a fixed order (see :func:`jacobian_triplets`), emitted as
    triplets or into CSR data (:func:`_emit`); returns the number of entries."""
    fill_state(q, v, theta_R, omega_R, m)
    st = m.state
    slot = m.slot
    dg = m.jdiag
    dg[:, :] = 0.0
    roots = m.roots
    nr = roots.shape[0]
    inv_l = m.inv_spacing
    cutoff = m.cutoff
    cut2 = cutoff * cutoff
    B = m.jtmp[24:27]   # ∂F_j/∂r_j of one pair (scratch: no allocation per call)
    Bv = m.jtmp[27:30]  # ∂F_j/∂v_j
    t = 0
    for p in range(pairs.shape[0]):
        j = pairs[p, 0]
        k = pairs[p, 1]
        sj = slot[j]
        sk = slot[k]
        if sj < 0 and sk < 0:
            continue
        dx = st[j, 0] - st[k, 0]
        dy = st[j, 1] - st[k, 1]
        dz = st[j, 2] - st[k, 2]
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= cut2:
            B[:, :] = 0.0
            Bv[:, :] = 0.0
        else:
            x = math.sqrt(r2)
            inv_x = 1.0 / x
            u0 = dx * inv_x
            u1 = dy * inv_x
            u2 = dz * inv_x
            w0 = st[j, 3] - st[k, 3]
            w1 = st[j, 4] - st[k, 4]
            w2 = st[j, 5] - st[k, 5]
            xdot = u0 * w0 + u1 * w1 + u2 * w2
            xi = x * inv_l
            poly = 1.0
            dpoly = 0.0
            for i in range(nr):
                di = xi - roots[i]
                dpoly = dpoly * di + poly  # product rule, running
                poly *= di
            S, dS = envelope(xi, m.xi_s, m.xi_R)
            # damping coefficient c(x): f, or f·S for the smooth weight, whose slope f S′/l
            # makes the damping force position-dependent: (dc/dx) ẋ joins the bond stiffness
            fco = (m.f * (1.0 - m.f_step * (1.0 - S))) if x < cutoff else 0.0
            kdamp = m.f * m.f_step * dS * inv_l * xdot
            F = m.force_scale * (poly * S) + fco * xdot
            kpos = m.stiffness_scale * (dpoly * S + poly * dS) + kdamp
            if m.st_n > 0:
                kb_ = staircase_basin(xi, m)
                if kb_ >= 0 and staircase_bond(j, k, m):
                    ph, dph = staircase_class_force(xi, kb_, m)
                    F = m.force_scale * ph + fco * xdot
                    kpos = m.stiffness_scale * dph + kdamp
            # wP = wᵀ(I - uuᵀ)/x
            wp0 = (w0 - xdot * u0) * inv_x
            wp1 = (w1 - xdot * u1) * inv_x
            wp2 = (w2 - xdot * u2) * inv_x
            Fx = F * inv_x
            r0 = kpos * u0 + fco * wp0
            r1 = kpos * u1 + fco * wp1
            r2_ = kpos * u2 + fco * wp2
            B[0, 0] = -(u0 * r0 + Fx * (1.0 - u0 * u0))
            B[0, 1] = -(u0 * r1 + Fx * (-u0 * u1))
            B[0, 2] = -(u0 * r2_ + Fx * (-u0 * u2))
            B[1, 0] = -(u1 * r0 + Fx * (-u1 * u0))
            B[1, 1] = -(u1 * r1 + Fx * (1.0 - u1 * u1))
            B[1, 2] = -(u1 * r2_ + Fx * (-u1 * u2))
            B[2, 0] = -(u2 * r0 + Fx * (-u2 * u0))
            B[2, 1] = -(u2 * r1 + Fx * (-u2 * u1))
            B[2, 2] = -(u2 * r2_ + Fx * (1.0 - u2 * u2))
            Bv[0, 0] = -fco * u0 * u0
            Bv[0, 1] = -fco * u0 * u1
            Bv[0, 2] = -fco * u0 * u2
            Bv[1, 0] = -fco * u1 * u0
            Bv[1, 1] = -fco * u1 * u1
            Bv[1, 2] = -fco * u1 * u2
            Bv[2, 0] = -fco * u2 * u0
            Bv[2, 1] = -fco * u2 * u1
            Bv[2, 2] = -fco * u2 * u2
        t = _place_pair_blocks(dg, rows, cols, index, valsK, valsC, t, j, k, sj, sk, B, Bv)
    rd = 3 * m.n_free
    if m.sl_n > 0:
        t = _slider_jacobian(m, rows, cols, index, valsK, valsC, t, B)
    if m.c_particle.shape[0]:
        t = _contact_jacobian(q, v, theta_R, omega_R, m, rows, cols, index, valsK, valsC, t, B, Bv)
    elif m.has_rotor:
        _emit(rows, cols, index, valsK, valsC, t, rd, rd, -m.rotor_k, -m.rotor_c)
        t += 1
    free = m.free
    for s in range(free.shape[0]):
        i = free[s]
        for a in range(3):
            for b in range(3):
                _emit(rows, cols, index, valsK, valsC, t, 3 * s + a, 3 * s + b, dg[i, 3 * a + b], dg[i, 9 + 3 * a + b])
                t += 1
    return t


@njit(**KERNEL)
def _stick_jacobian_blocks(m, c, ca, sa, px, py, pz, delta, g, Fv, dFdp, dFdth, K, W):
    """Add the stick spring's force to Fv and its ∂F/∂p, ∂F/∂θ to the contact's blocks (δ > 0).

    F = R f(q), f = −k_t(δ) Tᵀ ξ in the grip frame, q = Rᵀp: ∂F/∂p = R (∂f/∂q) Rᵀ with ∂f/∂q =
    −k_t' Tᵀξ e'ᵀ − k_t Tᵀ (∂ξ/∂u T + ∂ξ/∂δ e'ᵀ) (step mode: the midpoint rule's consistent
    tangent; ODE mode: ξ is state, only the first term), and ∂F/∂θ = x̂ × F − (∂F/∂p) g. No
    velocity terms: the stick law is rate-independent. ``K``, ``W``: 3×3 scratch.
    """
    Tb = m.fr_T[c]
    ex = m.c_exp
    kt = m.fr_kcoef * delta ** (ex - 1.0)
    dkt = kt * (ex - 1.0) / delta
    qx = px
    qy = ca * py + sa * pz
    qz = -sa * py + ca * pz
    if m.fr_ode[0] == 1:
        xa = m.fr_xi1[c, 0]
        xb = m.fr_xi1[c, 1]
        D00 = 0.0
        D01 = 0.0
        D10 = 0.0
        D11 = 0.0
        Dda = 0.0
        Ddb = 0.0
    else:
        xa, xb = stick_at(m, c, qx, qy, qz, delta)
        D00 = m.fr_dxu[c, 0]
        D01 = m.fr_dxu[c, 1]
        D10 = m.fr_dxu[c, 2]
        D11 = m.fr_dxu[c, 3]
        Dda = m.fr_dxd[c, 0]
        Ddb = m.fr_dxd[c, 1]
    en = m.c_normal[c]
    for a in range(3):
        txi = xa * Tb[0, a] + xb * Tb[1, a]  # (Tᵀ ξ)_a
        for b in range(3):
            # ∂ξ_α/∂q_b = Σ_β D_αβ T_βb + Dd_α e'_b
            dxa = D00 * Tb[0, b] + D01 * Tb[1, b] + Dda * en[b]
            dxb = D10 * Tb[0, b] + D11 * Tb[1, b] + Ddb * en[b]
            K[a, b] = -dkt * txi * en[b] - kt * (Tb[0, a] * dxa + Tb[1, a] * dxb)
    # W = R K Rᵀ (R about x: rows/columns 1, 2 turn by θ)
    for a in range(3):  # W = K Rᵀ
        W[a, 0] = K[a, 0]
        W[a, 1] = ca * K[a, 1] - sa * K[a, 2]
        W[a, 2] = sa * K[a, 1] + ca * K[a, 2]
    for b in range(3):  # K = R W
        K[0, b] = W[0, b]
        K[1, b] = ca * W[1, b] - sa * W[2, b]
        K[2, b] = sa * W[1, b] + ca * W[2, b]
    fgx = -kt * (xa * Tb[0, 0] + xb * Tb[1, 0])
    fgy = -kt * (xa * Tb[0, 1] + xb * Tb[1, 1])
    fgz = -kt * (xa * Tb[0, 2] + xb * Tb[1, 2])
    Fsx = fgx
    Fsy = ca * fgy - sa * fgz
    Fsz = sa * fgy + ca * fgz
    Fv[0] += Fsx
    Fv[1] += Fsy
    Fv[2] += Fsz
    xF = (0.0, -Fsz, Fsy)
    for a in range(3):
        dFdth[a] += xF[a] - (K[a, 0] * g[0] + K[a, 1] * g[1] + K[a, 2] * g[2])
        for b in range(3):
            dFdp[a, b] += K[a, b]


@njit(**KERNEL)
def _contact_jacobian(q, v, theta_R, omega_R, m, rows, cols, index, valsK, valsC, t, dFdp, dFdv):
    """Contact blocks of the Jacobian (mirrors the ``jacobian=True`` branch of contact_forces)."""
    st = m.state
    slot = m.slot
    k = m.c_k
    ex = m.c_exp
    cmax = m.c_damp
    dd = m.c_depth
    mu = m.c_mu
    vs = m.c_vs
    rad = m.c_radius
    rd = 3 * m.n_free
    theta_L = q[rd] if m.has_rotor else 0.0
    omega_L = v[rd] if m.has_rotor else 0.0
    w = m.jtmp  # scratch rows: 3-vectors of one contact
    e = w[0]
    et = w[1]
    g = w[2]
    vrel = w[3]
    vt = w[4]
    vhat = w[5]
    A = w[6]
    dFn_dp = w[7]
    dFdth = w[8]
    dFdom = w[9]
    dTdp = w[10]
    dTdv = w[11]
    dvt_dth = w[12]
    dvt_dom = w[13]
    Fv = w[14]
    P = w[15:18]
    FnG = w[18:21]
    dvt_dp = w[21:24]
    dT_dth_left = 0.0
    dT_dom_left = 0.0
    for c in range(m.c_particle.shape[0]):
        i = m.c_particle[c]
        si = slot[i]
        left = m.c_grip[c] == 0
        th = theta_L if left else theta_R
        om = omega_L if left else omega_R
        ca = math.cos(th)
        sa = math.sin(th)
        e[0] = m.c_normal[c, 0]
        e[1] = ca * m.c_normal[c, 1] - sa * m.c_normal[c, 2]
        e[2] = sa * m.c_normal[c, 1] + ca * m.c_normal[c, 2]
        et[0] = 0.0
        et[1] = -e[2]
        et[2] = e[1]
        px = st[i, 0]
        py = st[i, 1]
        pz = st[i, 2]
        delta = e[0] * px + e[1] * py + e[2] * pz + rad - m.c_offset[c]
        dF_dp_zero = not delta > 0.0
        dTth = 0.0
        dTom = 0.0
        if dF_dp_zero:
            dFdp[:, :] = 0.0
            dFdv[:, :] = 0.0
            dFdth[:] = 0.0
            dFdom[:] = 0.0
            dTdp[:] = 0.0
            dTdv[:] = 0.0
        else:
            g[0] = 0.0
            g[1] = -pz
            g[2] = py
            for a in range(3):
                vrel[a] = st[i, 3 + a] - om * g[a]
            ddot = e[0] * vrel[0] + e[1] * vrel[1] + e[2] * vrel[2]
            pen = delta
            elastic = k * pen**ex
            D = pen / dd
            if D > 1.0:
                D = 1.0
            c_eff = cmax * D * D * (3.0 - 2.0 * D)
            raw = elastic + c_eff * ddot
            pushing = raw > 0.0
            Fn = raw if pushing else 0.0
            for a in range(3):
                vt[a] = vrel[a] - ddot * e[a]
            s = math.sqrt(vt[0] * vt[0] + vt[1] * vt[1] + vt[2] * vt[2])
            phi, s_dphi = friction_phi(s, mu, vs)
            if m.c_secant > 0.0 and s_dphi < 0.0:
                # Newton tangent, not the derivative: along the slip the friction law's slope
                # is μ'(s) = φ + s φ' (zero once sliding), its secant is φ = μ(s)/s. Taking
                # the larger keeps the linear model pointing at s = 0, so an iterate that
                # slides is not thrown across the stick zone (the sigmoid's Newton cycle).
                s_dphi = 0.0
            for a in range(3):
                vhat[a] = vt[a] / s if s > 0.0 else 0.0
                Fv[a] = -Fn * e[a] - (Fn * phi) * vt[a]
                A[a] = e[a] + phi * vt[a]
            if pushing:
                sd = cmax * 6.0 * D * (1.0 - D) / dd  # STEP'(δ, 0, 0, d, c), zero once D = 1
                dFn_ddelta = k * ex * pen ** (ex - 1.0) + sd * ddot
                dFn_dddot = c_eff
            else:
                dFn_ddelta = 0.0
                dFn_dddot = 0.0
            # ∂δ̇/∂p = -ω eᵀX with X p = x̂ × p  →  -ω (0, e_z, -e_y)
            dFn_dp[0] = dFn_ddelta * e[0]
            dFn_dp[1] = dFn_ddelta * e[1] + dFn_dddot * (-om * e[2])
            dFn_dp[2] = dFn_ddelta * e[2] + dFn_dddot * (om * e[1])
            ddd_dth = et[0] * vrel[0] + et[1] * vrel[1] + et[2] * vrel[2]
            ddd_dom = -(e[0] * g[0] + e[1] * g[1] + e[2] * g[2])
            dFn_dth = dFn_ddelta * (et[0] * px + et[1] * py + et[2] * pz) + dFn_dddot * ddd_dth
            dFn_dom = dFn_dddot * ddd_dom
            for a in range(3):
                for b in range(3):
                    P[a, b] = (1.0 if a == b else 0.0) - e[a] * e[b]
                    FnG[a, b] = Fn * ((phi if a == b else 0.0) + s_dphi * vhat[a] * vhat[b])
            for a in range(3):
                # ∂v_t/∂p = -ω P X: columns (0, P[:,2], -P[:,1])
                dvt_dp[a, 0] = 0.0
                dvt_dp[a, 1] = -om * P[a, 2]
                dvt_dp[a, 2] = -om * (-P[a, 1])
                dvt_dom[a] = -(P[a, 0] * g[0] + P[a, 1] * g[1] + P[a, 2] * g[2])
                dvt_dth[a] = -(et[a] * ddot + e[a] * ddd_dth)
            for a in range(3):
                gth = 0.0
                gom = 0.0
                for mm in range(3):
                    gth += FnG[a, mm] * dvt_dth[mm]
                    gom += FnG[a, mm] * dvt_dom[mm]
                dFdth[a] = -A[a] * dFn_dth - gth - Fn * et[a]
                dFdom[a] = -A[a] * dFn_dom - gom
                for b in range(3):
                    sp_ = 0.0
                    sv_ = 0.0
                    for mm in range(3):
                        sp_ += FnG[a, mm] * dvt_dp[mm, b]
                        sv_ += FnG[a, mm] * P[mm, b]
                    dFdp[a, b] = -A[a] * dFn_dp[b] - sp_
                    dFdv[a, b] = -A[a] * (dFn_dddot * e[b]) - sv_
            if m.fr_on == 1:
                _stick_jacobian_blocks(m, c, ca, sa, px, py, pz, delta, g, Fv, dFdp, dFdth, w[30:33], w[33:36])
            # T = -F·g with ∂g/∂p = X: ∂T/∂p = -gᵀ ∂F/∂p - (0, F_z, -F_y)
            for b in range(3):
                dTdp[b] = -(g[0] * dFdp[0, b] + g[1] * dFdp[1, b] + g[2] * dFdp[2, b])
                dTdv[b] = -(g[0] * dFdv[0, b] + g[1] * dFdv[1, b] + g[2] * dFdv[2, b])
            dTdp[1] -= Fv[2]
            dTdp[2] -= -Fv[1]
            dTth = -(g[0] * dFdth[0] + g[1] * dFdth[1] + g[2] * dFdth[2])
            dTom = -(g[0] * dFdom[0] + g[1] * dFdom[1] + g[2] * dFdom[2])
        if left:
            dT_dth_left += dTth
            dT_dom_left += dTom
        if si < 0:
            continue
        _add_block(m.jdiag, i, dFdp, dFdv)
        if m.has_rotor and left:
            for a in range(3):
                _emit(rows, cols, index, valsK, valsC, t, 3 * si + a, rd, dFdth[a], dFdom[a])
                t += 1
            for a in range(3):
                _emit(rows, cols, index, valsK, valsC, t, rd, 3 * si + a, dTdp[a], dTdv[a])
                t += 1
    if m.has_rotor:
        _emit(rows, cols, index, valsK, valsC, t, rd, rd, dT_dth_left - m.rotor_k, dT_dom_left - m.rotor_c)
        t += 1
    return t


# ---- the slider law's blocks (core.slider) ----------------------------------------------------
@njit(**KERNEL)
def _slider_jacobian(m, rows, cols, index, valsK, valsC, t, B):
    """The sliders' stiffness blocks ``B = −[u k uᵀ + ΔF (I − uuᵀ)/x]`` with the step's consistent
    tangent ``k = (1 − η) A0 l [φ'(ξ − λ)(1 − dλ/dξ) − φ'(ξ)]`` (no velocity terms: the flow
    rule's λ₁ depends on the positions only). Diagonal blocks go to m.jdiag; returns t."""
    slot = m.slot
    dg = m.jdiag
    w = 1.0 - m.sl_eta
    Bv = m.jtmp[21:24]
    Bv[:, :] = 0.0
    for b in range(m.sl_n):
        j, k, u0, u1, u2, x, xi, xi_dot = bond_geometry(m, b)
        sj = slot[j]
        sk = slot[k]
        if sj < 0 and sk < 0:
            continue
        lam, dlam = bond_lambda(m, b, xi)
        ph_e, dph_e = paper_phi(xi - lam, m)
        ph, dph = paper_phi(xi, m)
        F = w * m.force_scale * (ph_e - ph)
        kb = w * m.stiffness_scale * (dph_e * (1.0 - dlam) - dph)
        Fx = F / x
        uu = (u0, u1, u2)
        for a in range(3):
            for c in range(3):
                B[a, c] = -(uu[a] * kb * uu[c] + Fx * ((1.0 if a == c else 0.0) - uu[a] * uu[c]))
        t = _place_pair_blocks(dg, rows, cols, index, valsK, valsC, t, j, k, sj, sk, B, Bv)
    return t
