"""scipy's Radau and BDF with two patches of their internals, and why each exists.

1. **Noise-tolerant Newton test** (Radau and BDF; issue 17). scipy declares a Newton
   iteration divergent whenever two successive increments do not shrink (rate ≥ 1), however
   small they are. The right-hand side of the paper's law with the literal damping weight is
   not smooth at the rest lattice: the pair damping ``f ẋ`` switches off at the cutoff 2l,
   where pairs of the rest lattice sit exactly (8 on the 16 lattice). Near rest the
   iteration stalls at increments of ~1e-7 of the error scale and scipy cuts the step to
   ~1e-12 s and never recovers (seen on the 63 lattice at t ≈ 2 µs with a tighter velocity
   scale). An increment below :data:`NEWTON_NOISE` (1 %) of the Newton tolerance counts as
   converged. ``scipy_ivp`` turns it on with the literal damping weight only
   (``material.damping_envelope = "step"`` weights f by the STEP envelope, nothing switches
   at 2l, and scipy's own test runs unchanged).
2. **BDF order cap** (:class:`CappedBDF`). scipy's BDF has no order option; its order
   selection reads the module constant ``scipy.integrate._ivp.bdf.MAX_ORDER`` (5) on every
   step. Orders ≥ 3 are not A-stable (``backends/scipy_ivp.py``'s docstring), so
   ``scipy-bdf`` caps the order (``max_order``, default 2).

Both swap a module attribute of ``scipy.integrate._ivp`` for the duration of the solver's own
``_step_impl`` only (restored on exit; single-threaded use). ``tests/test_scipy.py`` checks
that the cap holds and is undone, so a scipy release that changes these internals fails a
test instead of silently ignoring them. Moved here from ``backends/scipy_ivp.py`` (issue 18).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.integrate as si
from scipy.integrate._ivp import bdf as _bdf_module
from scipy.integrate._ivp import radau as _radau_module

__all__ = ["NEWTON_NOISE", "noise_tolerant_collocation", "noise_tolerant_bdf", "swapped", "NoiseTolerantRadau", "CappedBDF"]

#: a Newton increment below this fraction of the solver's Newton tolerance counts as converged
NEWTON_NOISE = 1e-2
_COLLOCATION = _radau_module.solve_collocation_system
_BDF_SYSTEM = _bdf_module.solve_bdf_system


def _rms(x):
    return float(np.linalg.norm(x) / math.sqrt(x.size))


def noise_tolerant_collocation(fun, t, y, h, Z0, scale, tol, LU_real, LU_complex, solve_lu):
    """scipy's Radau Newton iteration, plus: stagnation at the noise floor is convergence.

    scipy declares divergence whenever two successive increments do not shrink (rate ≥ 1),
    however small they are. Here the RHS is not smooth at the rest lattice — the pair damping
    switches off at the cutoff 2l, where pairs sit (module docstring) — so near rest the
    iteration stalls at increments of ~1e-7 of the error scale and scipy cuts the step to
    1e-12 s forever (the 63 lattice at t ≈ 2 µs). An iterate whose last increment is below
    ``NEWTON_NOISE × tol`` is accepted: it is that close to the Newton tolerance already.
    """
    last = {}

    def solve(LU, b):
        x = solve_lu(LU, b)
        last["complex" if np.iscomplexobj(x) else "real"] = x
        return x

    converged, k, Z, rate = _COLLOCATION(fun, t, y, h, Z0, scale, tol, LU_real, LU_complex, solve)
    if not converged and rate is not None and rate >= 1 and len(last) == 2:
        dW = np.stack([last["real"], last["complex"].real, last["complex"].imag])
        if np.all(np.isfinite(dW)) and _rms(dW / scale) < NEWTON_NOISE * tol:
            return True, k, Z, rate
    return converged, k, Z, rate


def noise_tolerant_bdf(fun, t_new, y_predict, c, psi, LU, solve_lu, scale, tol):
    """scipy's BDF Newton iteration with the noise-floor acceptance of :func:`noise_tolerant_collocation`.

    Parameters and returns are those of ``scipy.integrate._ivp.bdf.solve_bdf_system``.
    """
    last = []

    def solve(LU_, b):
        x = solve_lu(LU_, b)
        last.append(x)
        return x

    converged, k, y, d = _BDF_SYSTEM(fun, t_new, y_predict, c, psi, LU, solve, scale, tol)
    if not converged and len(last) >= 2 and np.all(np.isfinite(last[-1])) and _rms(last[-1] / scale) < NEWTON_NOISE * tol:
        return True, k, y, d
    return converged, k, y, d


class swapped:
    """Replace a module attribute for the duration of a ``with`` block (restored on exit).

    Parameters
    ----------
    module : module
        The module whose attribute is replaced (``scipy.integrate._ivp.bdf``, ``…radau``).
    name : str
        The attribute.
    value : object
        Its value inside the block.
    """

    def __init__(self, module, name, value):
        self.module, self.name, self.value = module, name, value

    def __enter__(self):
        self.saved = getattr(self.module, self.name)
        setattr(self.module, self.name, self.value)

    def __exit__(self, *exc):
        setattr(self.module, self.name, self.saved)


class NoiseTolerantRadau(si.Radau):
    """scipy's Radau with the noise-tolerant Newton test (:func:`noise_tolerant_collocation`).

    scipy reads its Newton routine from the module ``scipy.integrate._ivp.radau`` on every
    step; it is swapped for this solver's own steps only (single-threaded use).
    """

    noise_tolerant = True

    def _step_impl(self):
        if not self.noise_tolerant:
            return super()._step_impl()
        with swapped(_radau_module, "solve_collocation_system", noise_tolerant_collocation):
            return super()._step_impl()


class CappedBDF(si.BDF):
    """scipy's BDF with its order capped at ``max_order``.

    scipy's BDF has no order option: its order selection reads the module constant
    ``scipy.integrate._ivp.bdf.MAX_ORDER`` (5) on every step. The cap lowers that constant
    for the duration of this solver's own steps only (restored on exit; single-threaded
    use), together with the noise-tolerant Newton test (:func:`noise_tolerant_bdf`). ``tests/test_scipy.py`` checks that the cap holds, so a scipy release
    that changes this internal fails a test instead of silently ignoring the option.
    """

    max_order = 5
    noise_tolerant = True

    def _step_impl(self):
        newton = noise_tolerant_bdf if self.noise_tolerant else _bdf_module.solve_bdf_system
        with swapped(_bdf_module, "MAX_ORDER", min(self.max_order, _bdf_module.MAX_ORDER)), \
                swapped(_bdf_module, "solve_bdf_system", newton):
            return super()._step_impl()
