"""Integrator back ends behind one interface; :data:`BACKENDS` is the one registry."""
from .base import BACKENDS, OPTIONAL_BACKENDS, Backend, BackendError, Capabilities, Status, get_backend, register


def _load_all():
    """Import every back-end module so it registers (optional ones skip when their package is missing)."""
    import importlib
    import importlib.util

    for mod in ("numba_hht", "numba_explicit", "scipy_ivp", "heyoka_taylor", "lammps"):
        if importlib.util.find_spec(f"{__name__}.{mod}") is None:
            continue
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as exc:  # a back end whose optional dependency is absent
            if exc.name and exc.name.split(".")[0] in OPTIONAL_BACKENDS:
                continue
            raise


_load_all()

__all__ = ["BACKENDS", "OPTIONAL_BACKENDS", "Backend", "BackendError", "Capabilities", "Status", "get_backend", "register"]
