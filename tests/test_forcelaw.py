"""Pair force characteristic (paper eqs. 1, 3, 4; DESIGN §2): roots, stiffness signs, cutoff,
smoothness of the STEP envelope, exact potential, central-force symmetry, elastic constants.

Most checks are done on the dimensionless law φ(ξ) = F(ξ l)/(A0 l²), so that one tolerance
serves every lattice spacing and every A0; the physical law is always the one evaluated.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, strategies as st
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from macromol.core.forcelaw import ForceLaw, force_roots, lattice_distances
from macromol.core.step import eq4_coefficients, eq4_polynomial, step, step_second_derivative_jump

EPS = np.finfo(float).eps

# ----------------------------------------------------------------------- strategies
s_values = st.floats(0.5 + 1e-3, 1.0 - 1e-3)
p_values = st.integers(0, 4)
r_values = st.sampled_from([2, 3])
spacings = st.floats(1e-3, 2e-2)
A0_values = st.floats(3.0, 13.0).map(lambda e: 10.0**e)  # 1 kPa .. 10 TPa, log-uniform
eta_values = st.floats(0.0, 1e6)


@st.composite
def laws(draw, R=None, p=None, s=s_values):
    return ForceLaw(
        spacing=draw(spacings),
        A0=draw(A0_values),
        eta0=draw(eta_values),
        p=draw(p_values) if p is None else p,
        s=draw(s),
        interaction_range=draw(r_values) if R is None else R,
    )


def phi(law, xi):
    """Dimensionless positional force, evaluated through the physical law."""
    return law.positional_force(np.asarray(xi, dtype=float) * law.spacing) / law.force_scale


def dphi(law, xi):
    return law.stiffness(np.asarray(xi, dtype=float) * law.spacing) / (law.A0 * law.spacing)


def u(law, xi):
    return law.potential(np.asarray(xi, dtype=float) * law.spacing) / (law.A0 * law.spacing**3)


def u_rounding(law, xi):
    """Bound on the rounding of the exact potential (dimensionless): it is evaluated as
    polynomials in t = ξ - c, so ≈ 2 deg eps Σ|c_k||t|^k of the piece used, plus the error of
    the coefficients themselves (products and integration of polynomials): against a 40-digit
    mpmath quadrature that is ≤ 5e-16 in u for s ≤ 0.95 (it grows like 1/(1-s)³ beyond,
    which the first term covers), hence the 1e-14 floor."""
    c, xs, R, u_inner, u_outer = law._potential_pieces
    t = abs(float(xi) - c)
    bound = 0.0
    for P in (u_inner, u_outer):
        coef = np.abs(P.coef)
        bound = max(bound, 2 * len(coef) * EPS * float(np.sum(coef * t ** np.arange(len(coef)))))
    return bound + 1e-14


# ----------------------------------------------------------------------- roots (eq. 1)
def test_short_range_roots_are_eq1_exactly():
    r2, r3 = math.sqrt(2.0), math.sqrt(3.0)
    eq1 = np.array([1.0, (r2 + 1) / 2, r2, (r2 + r3) / 2, r3, (r3 + 2) / 2, 2.0])
    roots = force_roots(2)
    assert roots.shape == (7,)
    np.testing.assert_array_equal(roots, eq1)  # bit for bit


def test_medium_range_has_15_roots_and_no_sqrt7():
    d = lattice_distances(3)
    np.testing.assert_allclose(d**2, [1, 2, 3, 4, 5, 6, 8, 9], rtol=4 * EPS)
    assert not np.any(np.isclose(d, math.sqrt(7.0), rtol=1e-12))
    roots = force_roots(3)
    assert roots.shape == (15,)
    assert np.all(np.diff(roots) > 0)
    # lattice distances at even positions, neighbour midpoints between them
    np.testing.assert_allclose(roots[::2], d, rtol=2 * EPS)
    np.testing.assert_allclose(roots[1::2], 0.5 * (d[:-1] + d[1:]), rtol=2 * EPS)
    assert not np.any(np.isclose(roots, math.sqrt(7.0), rtol=1e-12))


@given(laws())
def test_force_vanishes_at_every_root(law):
    # one factor (x/l - a_i) is ~a_i·eps after the round trip x = a_i l, x/l: |F| ≲ 4 eps·a_i·|φ'(a_i)|
    F = law.positional_force(law.roots) / law.force_scale
    bound = 8 * EPS * law.unit_roots * np.abs(dphi(law, law.unit_roots)) + 1e-30
    assert np.all(np.abs(F) <= bound), (F, bound)
    assert np.max(np.abs(F)) <= 1e-12


# ----------------------------------------------------------------------- stiffness signs
@given(laws())
def test_stiffness_alternates_over_roots_inside_the_envelope(law):
    xi = law.unit_roots
    k = dphi(law, xi)
    # scale of a genuinely non-zero stiffness: the smallest |φ'| at a simple root here is ~1e-6
    tiny = 1e-12
    S = law._envelope(xi)
    use = (np.abs(k) > tiny) & (S > 0)
    if law.p >= 1:
        assert not use[0]  # F'(l) = 0: multiple root
    signs = np.sign(k[use])
    assert len(signs) == len(xi) - (2 if law.p >= 1 else 1)  # all but l (p ≥ 1) and the cutoff
    assert np.all(signs[:-1] * signs[1:] < 0), k
    # positive at the lattice distances inside the cutoff (stable), negative at the midpoints
    lattice = np.isin(np.arange(len(xi)), np.arange(0, len(xi), 2))
    inner = use & lattice
    assert np.all(k[inner] > 0), k
    assert np.all(k[use & ~lattice] < 0), k


@given(laws(), st.integers(1, 4))
def test_nearest_neighbour_stiffness_vanishes_for_p_at_least_1(law, p):
    law = ForceLaw(law.spacing, law.A0, law.eta0, p, law.s, law.interaction_range)
    # (ξ-1)^(p+1) Π(...) has a multiple root at 1: φ'(1) is eps-level only
    assert abs(dphi(law, 1.0)) <= 1e-13
    assert abs(dphi(law, 1.0)) <= 1e-6 * abs(dphi(law, law.unit_roots[2]))


@given(laws())
def test_stiffness_at_cutoff_is_zero(law):
    # DESIGN: "at 2l it is zero because S'(2l)=0" (and S(2l)=0 and 2l is a root)
    # exactly 0 in exact arithmetic; x = R l, x/l may round to just below R (O((ξ-R)²) there)
    assert abs(dphi(law, float(law.interaction_range))) <= 1e-24


@given(laws(), st.floats(0.5 + 1e-6, 1.0 - 1e-6))
def test_compressed_nearest_pair_repulsive_for_even_p_attractive_for_odd_p(law, xi):
    f = phi(law, xi)
    if law.p % 2 == 0:
        assert f < 0, f
    else:
        assert f > 0, f


@given(laws(), st.floats(0.5 + 1e-6, 1.0 - 1e-6))
def test_compression_flag_says_what_phi_does(law, xi):
    # the flag show/run warn on (issue 16) is the sign of φ below l, not a rule of thumb
    assert law.nearest_bond_attracts_in_compression == bool(phi(law, xi) > 0)


@given(laws(), st.floats(1e-6, 1.0 - 1e-6))
def test_stretched_nearest_pair_attracts(law, frac):
    xi = 1.0 + frac * (law.unit_roots[1] - 1.0)
    assert phi(law, xi) > 0


# ----------------------------------------------------------------------- cutoff
@given(laws(), st.floats(1.0 + 1e-12, 5.0), st.floats(-1e3, 1e3))
def test_force_and_damping_vanish_at_and_beyond_cutoff(law, factor, xdot):
    beyond = np.array([factor * law.cutoff, law.cutoff * (1 + 4 * EPS), 10 * law.cutoff])
    assert np.all(law.positional_force(beyond) == 0.0)
    assert np.all(law.force(beyond, xdot) == 0.0)
    assert np.all(law.damping_coefficient(beyond) == 0.0)
    assert np.all(law.stiffness(beyond) == 0.0)
    assert np.all(law.potential(beyond) == 0.0)
    # at x = R l itself the damping is off (x < cutoff is false) and the positional law is
    # zero up to rounding: x/l may round to just below R, where φ, φ', u are O((ξ-R)²)
    xc = law.cutoff
    assert law.damping_coefficient(xc) == 0.0
    assert law.force(xc, xdot) == law.positional_force(xc)
    assert abs(float(law.positional_force(xc))) <= 1e-30 * law.force_scale
    assert abs(float(law.stiffness(xc))) <= 1e-24 * law.A0 * law.spacing
    assert abs(float(law.potential(xc))) <= 4 * u_rounding(law, law.interaction_range) * law.A0 * law.spacing**3
    # just inside, the damping acts with the raw f of eq. (3)
    xin = np.nextafter(law.cutoff, 0.0) * (1 - 4 * EPS)
    assert law.damping_coefficient(xin) == law.f
    assert float(law.force(xin, xdot) - law.positional_force(xin)) == pytest.approx(law.f * xdot, rel=1e-12, abs=1e-300)


# ----------------------------------------------------------------------- smoothness (C¹, not C²)
def one_sided(f, x0, h):
    """Left/right limits (linear extrapolation, error h²|f''|) and one-sided derivatives
    (second-order one-sided differences, error h²|f'''|/3)."""
    fm1, fm2, f0, fp1, fp2 = (f(x0 + k * h) for k in (-1, -2, 0, 1, 2))
    left, right = 2 * fm1 - fm2, 2 * fp1 - fp2
    dleft = (3 * f0 - 4 * fm1 + fm2) / (2 * h)
    dright = (-3 * f0 + 4 * fp1 - fp2) / (2 * h)
    return left, right, dleft, dright


def envelope_width(law):
    return law.interaction_range * (1.0 - law.s)  # w = R(1-s), in units of l


# The one-sided step is h = 1e-4 w, w = R(1-s) the envelope width. With φ = P S, S a cubic
# of curvature 6/w² and third derivative 12/w³, and |P''| ≤ 240, |P'''| ≲ 1e4 on [1, R]:
#   value limits:  h²|φ''|  ≤ 1e-8 (6|φ| + 3 w|φ'| + 240 w²)
#   slope limits:  h²|φ'''|/3 ≤ 1e-8 (4|φ|/w + 6|φ'| + 360 w + 4e3 w²)
# A jump in value would be of the size of φ, one in slope of φ S' ~ |φ|/w: ≥ 1e4× these.
def value_tol(f0, df0, w):
    return 1e-7 * (abs(f0) + w * abs(df0) + 240 * w * w) + 64 * EPS * abs(f0) + 1e-300


def slope_tol(f0, df0, w):
    return 1e-7 * (abs(f0) / w + abs(df0) + 360 * w + 4e3 * w * w) + 64 * EPS * abs(f0) / (1e-4 * w)


@pytest.mark.parametrize("where", ["envelope_start", "cutoff"])
@given(law=laws())
def test_force_is_c1_at_envelope_ends(law, where):
    x0 = law.envelope_start / law.spacing if where == "envelope_start" else float(law.interaction_range)
    w = envelope_width(law)
    left, right, dl, dr = one_sided(lambda xi: float(phi(law, xi)), x0, 1e-4 * w)
    f0, k0 = float(phi(law, x0)), float(dphi(law, x0))
    assert abs(left - right) <= value_tol(f0, k0, w)
    assert abs(left - f0) <= value_tol(f0, k0, w)
    assert abs(dl - dr) <= slope_tol(f0, k0, w)
    assert abs(dl - k0) <= slope_tol(f0, k0, w) and abs(dr - k0) <= slope_tol(f0, k0, w)


@pytest.mark.parametrize("where", ["envelope_start", "cutoff"])
@given(law=laws())
def test_envelope_is_c1_at_its_ends(law, where):
    R = law.interaction_range
    x0 = R * law.s if where == "envelope_start" else float(R)
    w = envelope_width(law)
    h = 1e-4 * w
    S = lambda xi: float(law._envelope(xi))  # noqa: E731
    left, right, dl, dr = one_sided(S, x0, h)
    # S is a cubic inside: limits exact to h² 6/w² = 6e-8, slopes to h² (12/w³)/3 = 4e-8/w
    assert abs(left - right) <= 6e-8 + 8 * EPS
    assert abs(dl - dr) <= 4e-8 / w + 16 * EPS / h
    assert float(law._envelope(x0)) == (1.0 if where == "envelope_start" else 0.0)
    assert float(law._envelope_derivative(x0)) == 0.0


def second_one_sided(f, x0, h, side):
    """One-sided second derivative (2f0 - 5f1 + 4f2 - f3)/h², exact for cubics."""
    f0, f1, f2, f3 = (f(x0 + side * k * h) for k in range(4))
    return (2 * f0 - 5 * f1 + 4 * f2 - f3) / h**2


@given(st.floats(-1.0, 1.0), st.floats(1e-3, 10.0), st.floats(-5.0, 5.0), st.floats(-5.0, 5.0))
def test_step_second_derivative_jump_matches_measurement(x0, width, h0, h1):
    assume(abs(h1 - h0) > 1e-3 * max(abs(h0), abs(h1), 1.0))
    x1 = x0 + width
    f = lambda x: float(step(x, x0, h0, x1, h1))  # noqa: E731
    h = 1e-3 * width
    jumps = []
    for xe in (x0, x1):
        jumps.append(second_one_sided(f, xe, h, +1) - second_one_sided(f, xe, h, -1))
    expected = step_second_derivative_jump(x0, h0, x1, h1)
    a = 6.0 * (h1 - h0) / (x1 - x0) ** 2
    # rounding: 12 eps max|h| / h² relative to |a| → ≤ 2e-10 max|h|/|h1-h0| (here ≤ 1e-6)
    tol = 1e-6 * abs(a)
    assert abs(jumps[0] - expected[0]) <= tol, (jumps, expected)
    assert abs(jumps[1] - expected[1]) <= tol, (jumps, expected)
    # both jumps are +6(h1-h0)/(x1-x0)²: S'' goes 0 → +a at x0 and -a → 0 at x1
    assert expected == pytest.approx((a, a), rel=1e-14)


@pytest.mark.parametrize("where", ["envelope_start", "cutoff"])
@given(law=laws(s=st.floats(0.51, 0.95)))
def test_force_second_derivative_jump(law, where):
    # φ = P·S with P smooth and S'' jumping by -6/(R(1-s))² at R s and by the same at R:
    # φ'' jumps by P(x0)·that. At the cutoff P(R) = 0 (R is a root), so F is C² there; the only
    # second-derivative jump of the force is at the envelope start.
    R = law.interaction_range
    x0 = R * law.s if where == "envelope_start" else float(R)
    w = envelope_width(law)
    f = lambda xi: float(phi(law, xi))  # noqa: E731
    P0 = float(phi(law, x0)) if where == "envelope_start" else 0.0
    expected = P0 * (-6.0 / w**2)
    est = []
    for h in (2e-4 * w, 1e-4 * w):
        est.append(second_one_sided(f, x0, h, +1) - second_one_sided(f, x0, h, -1))
    jump = (4 * est[1] - est[0]) / 3  # Richardson: the one-sided formulas are O(h²)
    # s ≤ 0.95 keeps the rounding 12 eps |φ|/h² small; measured error ≤ 2e-7 over the space,
    # against natural sizes of φ'' here of 1e-3 .. 1 (s → 1 would need h ≪ w ≪ 1: rounding)
    assert abs(jump - expected) <= 1e-6 + 1e-4 * abs(expected), (jump, expected)


# ----------------------------------------------------------------------- eq. (4)
def _eq4_rounding(x, s, L):
    a, b, c, d = eq4_coefficients(s, L)
    return 32 * EPS * (abs(a) * x**3 + abs(b) * x**2 + abs(c) * x + abs(d))


@given(s_values, spacings, st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20))
def test_eq4_read_with_cutoff_is_the_envelope(s, l, fracs):
    # eq. (4) with its l read as the cutoff 2l is STEP(x, 2 s l, 1, 2 l, 0)
    x = 2 * s * l + np.array(fracs) * (2 * l - 2 * s * l)
    got = eq4_polynomial(x, s, 2 * l)
    np.testing.assert_array_less(np.abs(got - step(x, 2 * s * l, 1.0, 2 * l, 0.0)), _eq4_rounding(x, s, 2 * l) + 1e-15)
    law = ForceLaw(spacing=l, A0=1.0, s=s, interaction_range=2)
    env = law._envelope(x / l)
    np.testing.assert_array_less(np.abs(got - env), _eq4_rounding(x, s, 2 * l) + 1e-14)


@given(s_values, spacings, st.lists(st.floats(0.0, 1.0), min_size=1, max_size=20))
def test_eq4_as_printed_is_step_on_s_l_to_l(s, l, fracs):
    x = s * l + np.array(fracs) * (l - s * l)
    got = eq4_polynomial(x, s, l)
    np.testing.assert_array_less(np.abs(got - step(x, s * l, 1.0, l, 0.0)), _eq4_rounding(x, s, l) + 1e-15)
    # the end values of the printed form: 1 at s·l, 0 at l
    assert float(eq4_polynomial(s * l, s, l)) == pytest.approx(1.0, abs=_eq4_rounding(s * l, s, l) + 1e-15)
    assert float(eq4_polynomial(l, s, l)) == pytest.approx(0.0, abs=_eq4_rounding(l, s, l) + 1e-15)


# ----------------------------------------------------------------------- exact potential
@given(laws(), st.floats(0.0, 1.0))
def test_potential_derivative_is_force_central_differences(law, frac):
    R = law.interaction_range
    xi = 0.5 + frac * (1.1 * R - 0.5)
    h = 1e-4 * envelope_width(law)
    du = (u(law, xi + h) - u(law, xi - h)) / (2 * h)
    # truncation h²|φ''|/6 ≤ 1e-8 w² (6|φ|/w² + 3|φ'|/w + 240)/6 ; rounding 4 eps |u|/h
    f0, k0 = float(phi(law, xi)), float(dphi(law, xi))
    tol = 1e-7 * (abs(f0) + h / 1e-4 * abs(k0) + 240 * (h / 1e-4) ** 2) + 2 * u_rounding(law, xi) / h
    assert abs(du - f0) <= tol, (xi, du, f0, tol)


@given(laws(), st.floats(0.5, 1.2), st.floats(0.5, 1.2))
def test_potential_difference_is_integral_of_force(law, fa, fb):
    R = law.interaction_range
    a, b = sorted((fa * R * law.spacing * 0.9, fb * R * law.spacing * 0.9))
    brk = [x for x in (law.envelope_start, law.cutoff) if a < x < b]
    val, err = quad(law.positional_force, a, b, points=brk or None, epsabs=1e-15 * law.A0 * law.spacing**3,
                    epsrel=1e-12, limit=200)
    dU = float(law.potential(b) - law.potential(a))
    # u is evaluated as polynomials in t = ξ - c: its rounding bound, in the energy unit A0 l³
    ur = u_rounding(law, a / law.spacing) + u_rounding(law, b / law.spacing)
    tol = 1e-12 * abs(val) + 2 * ur * law.A0 * law.spacing**3 + 2 * err
    assert abs(dU - val) <= tol, (dU, val, tol)


@given(laws())
def test_potential_continuous_at_envelope_start_and_cutoff(law):
    w = envelope_width(law)
    for x0 in (law.envelope_start / law.spacing, float(law.interaction_range)):
        left, right, dl, dr = one_sided(lambda xi: float(u(law, xi)), x0, 1e-4 * w)
        f0, k0 = float(phi(law, x0)), float(dphi(law, x0))
        u0 = float(u(law, x0))
        # u'' = φ' so the value limits agree to h²|φ'| ; slopes (u' = φ) to h²|φ''|/3
        ur = u_rounding(law, x0)
        assert abs(left - right) <= 1e-8 * w * w * abs(k0) + 4 * ur, (left, right, ur)
        assert abs(dl - f0) <= value_tol(f0, k0, w) + 8 * ur / (1e-4 * w)
        assert abs(dr - f0) <= value_tol(f0, k0, w) + 8 * ur / (1e-4 * w)
    assert abs(float(law.potential(law.cutoff))) <= 4 * u_rounding(law, law.interaction_range) * law.A0 * law.spacing**3
    assert float(law.potential(law.cutoff * (1 + 4 * EPS))) == 0.0


# ----------------------------------------------------------------------- central-force symmetry
def pair_force_on_j(law, d, w):
    """Vector force on particle j from k, d = r_j - r_k, w = v_j - v_k (eq. 3 along d)."""
    x = np.linalg.norm(d)
    xdot = d @ w / x
    return -law.force(x, xdot) * d / x


@given(laws(), st.integers(0, 2**32 - 1))
def test_pair_force_equal_opposite_and_objective(law, seed):
    rng = np.random.default_rng(seed)
    rj, rk = rng.normal(size=3) * law.spacing, rng.normal(size=3) * law.spacing
    d = rj - rk
    d *= rng.uniform(0.6, 1.05 * law.interaction_range) * law.spacing / np.linalg.norm(d)
    rj = rk + d
    vj, vk = rng.normal(size=3), rng.normal(size=3)
    fj = pair_force_on_j(law, rj - rk, vj - vk)
    fk = pair_force_on_j(law, rk - rj, vk - vj)
    scale = np.linalg.norm(fj) + law.force_scale  # A0 l²: the unit of the positional force
    np.testing.assert_allclose(fj + fk, 0.0, atol=4 * EPS * scale)
    # rigid motion: rotate positions and velocities, translate positions
    Q = Rotation.random(random_state=rng).as_matrix()
    shift = rng.normal(size=3) * 0.1
    rj2, rk2 = Q @ rj + shift, Q @ rk + shift
    fj2 = pair_force_on_j(law, rj2 - rk2, Q @ vj - Q @ vk)
    np.testing.assert_allclose(fj2, Q @ fj, atol=1e-12 * scale, rtol=0)
    assert abs(np.linalg.norm(fj2) - np.linalg.norm(fj)) <= 1e-12 * scale
    # the force acts along the line of centres
    np.testing.assert_allclose(np.cross(fj, d), 0.0, atol=8 * EPS * scale * np.linalg.norm(d))


# ----------------------------------------------------------------------- elastic constants
@given(laws())
def test_cauchy_relation(law):
    c = law.elastic_constants()
    assert c["C12"] == c["C44"]


@given(laws(R=2))
def test_short_range_elastic_constants_formula(law):
    l = law.spacing
    k1, k2, k3 = (float(law.stiffness(l * math.sqrt(n))) for n in (1, 2, 3))
    c = law.elastic_constants()
    assert c["C11"] == pytest.approx((k1 + 2 * k2 + 4 * k3 / 3) / l, rel=1e-12)
    assert c["C12"] == pytest.approx((k2 + 4 * k3 / 3) / l, rel=1e-12)
    assert c["C44"] == pytest.approx((k2 + 4 * k3 / 3) / l, rel=1e-12)


def _lattice_vectors(R):
    rng = range(-R, R + 1)
    return np.array([v for v in itertools.product(rng, rng, rng) if 0 < sum(t * t for t in v) <= R * R], float)


@given(laws())
def test_elastic_constants_match_shell_sum(law):
    # independent lattice sum C_ijkl = (1/2 l³) Σ_d k(|d|) |d|² n_i n_j n_k n_l, bond by bond
    vec = _lattice_vectors(law.interaction_range)
    C11 = C12 = 0.0
    for v in vec:
        d = float(np.linalg.norm(v))
        k = float(law.stiffness(d * law.spacing))
        n = v / d
        C11 += 0.5 * k * d * d * n[0] ** 4 / law.spacing
        C12 += 0.5 * k * d * d * n[0] ** 2 * n[1] ** 2 / law.spacing
    c = law.elastic_constants()
    assert c["C11"] == pytest.approx(C11, rel=1e-12)
    assert c["C12"] == pytest.approx(C12, rel=1e-12)


def _energy_density(law, F):
    """Energy per unit volume of the infinite lattice under the homogeneous deformation F."""
    vec = _lattice_vectors(law.interaction_range) * law.spacing
    x = np.linalg.norm(vec @ F.T, axis=1)
    return 0.5 * float(np.sum(law.potential(x))) / law.spacing**3


@given(laws(R=2))
def test_shear_constant_matches_strain_energy(law):
    # Independent of the stiffness: from the exact potential, simple shear γ of the infinite
    # lattice stores W(γ) = W0 + ½ C44 γ² + O(γ⁴) (no pre-stress: every lattice distance is a
    # root; for R = 2 no bond crosses the cutoff under simple shear, so W is smooth).
    # Richardson on central second differences, γ = 2e-3 and 1e-3: error O(γ⁴) ≲ 1e-9 relative.
    I = np.eye(3)
    G = np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]], float)
    W0 = _energy_density(law, I)
    D = lambda e: (_energy_density(law, I + e * G) - 2 * W0 + _energy_density(law, I - e * G)) / e**2  # noqa: E731
    C44 = (4 * D(1e-3) - D(2e-3)) / 3
    expected = law.elastic_constants()["C44"]
    tol = 1e-6 * abs(expected) + 64 * EPS * abs(W0) / 1e-6
    assert abs(C44 - expected) <= tol, (C44, expected)


@given(A0_values, p_values, s_values, r_values)
def test_elastic_constants_independent_of_spacing(A0, p, s, R):
    a = ForceLaw(1e-3, A0, 0.0, p, s, R).elastic_constants()
    b = ForceLaw(1e-2, A0, 0.0, p, s, R).elastic_constants()
    for key in ("C11", "C12", "C44"):
        assert a[key] == pytest.approx(b[key], rel=1e-12)
    assert a["C44"] > 0


def test_design_stiffness_orders_of_magnitude():
    # DESIGN §4: with s = 0.75, φ' at l, l√2, l√3 ≈ 0.0312, 0.00115, 0.00039; ~27× ratio
    law = ForceLaw(spacing=1.0, A0=1.0, s=0.75)
    k = dphi(law, np.sqrt([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(k, [0.0312, 0.00115, 0.00039], rtol=0.02)
    assert 26 < k[0] / k[1] < 28


# ----------------------------------------------------------------------- damping weight (issue 17)
@given(laws(), st.floats(0.0, 1.0), st.floats(-1e3, 1e3))
def test_smooth_damping_weight_is_the_envelope(law, frac, xdot):
    smooth = ForceLaw(spacing=law.spacing, A0=law.A0, eta0=max(law.eta0, 1.0), p=law.p, s=law.s,
                      interaction_range=law.interaction_range, damping_envelope="step")
    R, l = smooth.interaction_range, smooth.spacing
    # f up to R s l (the literal f there), STEP down to 0 at R l, 0 beyond
    x_in = (0.5 + frac * (R * smooth.s - 0.5)) * l
    assert smooth.damping_coefficient(x_in) == pytest.approx(smooth.f, rel=1e-15)
    x = (R * smooth.s + frac * R * (1 - smooth.s)) * l
    assert smooth.damping_coefficient(x) == pytest.approx(smooth.f * step(x / l, R * smooth.s, 1.0, R, 0.0), rel=1e-12, abs=1e-300)
    assert float(smooth.damping_coefficient(R * l)) == 0.0
    assert float(smooth.damping_coefficient(1.5 * R * l)) == 0.0
    # the difference cancels the positional part: its rounding is the absolute tolerance
    assert float(smooth.force(x, xdot) - smooth.positional_force(x)) == pytest.approx(
        float(smooth.damping_coefficient(x)) * xdot, rel=1e-12, abs=4 * EPS * abs(float(smooth.positional_force(x))) + 1e-300)


@given(laws(), st.floats(0.02, 0.98))
def test_smooth_damping_weight_derivative_is_its_slope(law, frac):
    smooth = ForceLaw(spacing=law.spacing, A0=law.A0, eta0=1e4, p=law.p, s=law.s,
                      interaction_range=law.interaction_range, damping_envelope="step")
    R, l = smooth.interaction_range, smooth.spacing
    x = (R * smooth.s + frac * R * (1 - smooth.s)) * l
    h = 1e-6 * R * (1 - smooth.s) * l
    fd = (smooth.damping_coefficient(x + h) - smooth.damping_coefficient(x - h)) / (2 * h)
    assert float(smooth.damping_coefficient_derivative(x)) == pytest.approx(float(fd), rel=1e-6, abs=1e-9 * smooth.f / l)
    # continuous at the cutoff (the literal weight jumps from f to 0 there)
    assert float(smooth.damping_coefficient(np.nextafter(R * l, 0.0))) <= 1e-20 * smooth.f
    assert float(law.damping_coefficient_derivative(x)) == 0.0


def test_damping_weight_names_what_is_allowed():
    with pytest.raises(ValueError, match="damping_envelope = 'smooth' is not allowed: literal or step"):
        ForceLaw(spacing=1e-3, A0=1.0, damping_envelope="smooth")
