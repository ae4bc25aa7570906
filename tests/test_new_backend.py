"""Adding a back end is one new file (issue 18): what a caller needs about it is on the back end.

The test writes a one-file back end (scipy's RK45 on the shared compiled right-hand side, with
its colour, marker and ladders) into a package of its own, registers it the way a new file of
``macromol/backends/`` is registered (:func:`~macromol.backends.base.load_backends` finds every
module with a ``@register`` class), and shows that the registry, the command line's knob
translation, the verification and work–precision ladders and the figures' colours take it
with no other edit.
"""
from __future__ import annotations

import sys
import textwrap

import pytest

from macromol.backends import BACKENDS, get_backend
from macromol.backends.base import Ladder, backend_modules, load_backends

NEW_BACKEND = textwrap.dedent('''
    """scipy's RK45 (Dormand–Prince 5(4)): the one file of a new back end."""
    import scipy.integrate as si

    from macromol.backends.base import Capabilities, Ladder, register
    from macromol.backends.scipy_ivp import ScipyDOP853


    @register
    class ScipyRK45(ScipyDOP853):
        """Explicit Runge–Kutta 5(4) on the shared compiled right-hand side."""

        name = "scipy-rk45"
        method = "RK45"
        solver_class = si.RK45
        capabilities = Capabilities(kind="explicit", order=5, adaptive=True, native_events=True,
                                    uses_jacobian=False, knob="rtol")
        colour, marker = "#123456", "h"
        verify_ladder = Ladder("rtol", (1e-3, 1e-5))
        work_precision_ladder = Ladder("rtol", (1e-2, 1e-4), {"events": False})
''')


@pytest.fixture
def new_backend(tmp_path, monkeypatch):
    pkg = tmp_path / "newbackends"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "helpers.py").write_text('"""not a back end: no @register class"""\n')
    (pkg / "scipy_rk45.py").write_text(NEW_BACKEND)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        yield pkg
    finally:
        BACKENDS.pop("scipy-rk45", None)
        for mod in [m for m in sys.modules if m == "newbackends" or m.startswith("newbackends.")]:
            del sys.modules[mod]


def test_a_new_backend_is_one_file(new_backend):
    from macromol import plots
    from macromol.benchmarks.work_precision import knob_range
    from macromol.verification import dynamics

    # found by its @register, beside the shipped modules (which this package does not have)
    assert [m for m in backend_modules("newbackends") if m not in ("numba_hht", "numba_explicit", "scipy_ivp",
                                                                   "heyoka_taylor", "lammps")] == ["scipy_rk45"]
    load_backends("newbackends")
    cls = get_backend("scipy-rk45")
    assert cls.__name__ == "ScipyRK45" and "scipy-rk45" in BACKENDS
    # the command line's --tol, and the option check that runs before any folder is touched
    assert cls.tolerance_option() == "rtol"
    assert cls.validate_options({cls.tolerance_option(): 1e-5})["rtol"] == 1e-5
    # its own ladders in `macromol verify` and in the work–precision sweep
    assert dynamics._ladder("scipy-rk45") == ("rtol", (1e-3, 1e-5))
    assert knob_range("scipy-rk45") == ("rtol", (1e-2, 1e-4), {"events": False})
    # its colour and marker in every figure
    assert plots.backend_colour("scipy-rk45") == "#123456"
    assert plots.backend_marker("scipy-rk45") == "h"


def test_the_shipped_backends_carry_their_own_metadata():
    """Every shipped back end says its ladder and its figures' colour itself (lammps draws in a
    palette colour, as before)."""
    from macromol import plots

    for name, cls in BACKENDS.items():
        assert isinstance(cls.verify_ladder, Ladder), name
        assert isinstance(cls.work_precision_ladder, Ladder), name
        assert cls.verify_ladder.option in cls.options or cls.verify_ladder.option == "dt_factor", name
        assert plots.backend_colour(name).startswith("#")
        assert cls.tolerance_option() in ("tol", "rtol")
