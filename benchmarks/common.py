"""Shared pieces of the asv suite (scipy ``benchmarks/common.py`` style).

``safe_import`` lets a module import an optional back end without breaking collection when
it is missing; :func:`require_backend` skips (``NotImplementedError``) a parameter whose
back end is not registered here; :func:`is_xslow` gates the long cases behind
``MACROMOL_BENCH_XSLOW=1`` so ``asv run --quick`` in CI stays short.
"""
from __future__ import annotations

import os
from contextlib import contextmanager

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # asv runs each benchmark in a fresh process

def _shipped_backends() -> tuple:
    # the registry's back ends, then the optional ones this machine lacks (registered only where
    # their package is installed): the same grid, and result history, on every machine, and a
    # new back end joins it with its own file
    from macromol.backends import BACKENDS, OPTIONAL_BACKENDS

    return (*BACKENDS, *(name for name in OPTIONAL_BACKENDS if name not in BACKENDS))


#: every back end the project ships; the optional ones skip where their package is missing
ALL_BACKENDS = _shipped_backends()
LATTICES = ("16", "63")


def stability_limited(cls) -> bool:
    """A back end whose step is stability-limited (explicit adaptive, Taylor: scipy-dop853,
    heyoka), read from its capabilities: its runs take minutes even on small cases and join
    only with MACROMOL_BENCH_XSLOW=1.

    Parameters
    ----------
    cls : type
        A back-end class.
    """
    c = cls.capabilities
    return c.kind == "taylor" or (c.kind == "explicit" and c.adaptive)


class Benchmark:
    """Base class with the suite's defaults (scipy's ``Benchmark``)."""

    timeout = 300.0


@contextmanager
def safe_import():
    """``with safe_import(): import heyoka`` — a missing optional package is not an error."""
    try:
        yield
    except ImportError:
        pass


def is_xslow() -> bool:
    """True when the long cases are wanted (``MACROMOL_BENCH_XSLOW=1``)."""
    return os.environ.get("MACROMOL_BENCH_XSLOW", "0") not in ("", "0")


def require_backend(name: str):
    """The registered back-end class, or ``NotImplementedError`` (asv: skipped) when it is absent."""
    from macromol.backends import BACKENDS

    if name not in BACKENDS:
        raise NotImplementedError(f"back end {name!r} is not available here")
    return BACKENDS[name]


def require_scene(name: str, model) -> None:
    """``NotImplementedError`` (asv: skipped) when back end ``name`` refuses ``model``'s scene at
    ``prepare()`` — its module's ``unsupported(model)`` gives the reason (lammps: the elastic-stick friction, the
    yielding laws, the step damping weight, gravity)."""
    import sys

    cls = require_backend(name)
    check = getattr(sys.modules[cls.__module__], "unsupported", None)
    reason = check(model) if check is not None else None
    if reason:
        raise NotImplementedError(f"{name}: {reason}")


def require_xslow(reason: str = "") -> None:
    if not is_xslow():
        raise NotImplementedError(f"long case{': ' + reason if reason else ''}; set MACROMOL_BENCH_XSLOW=1")


def build_model(lattice: str, scene: str = "reversed-torsion", overrides=()):
    from macromol.core import build_model as _build, load_scene

    return _build(load_scene(scene, overrides=list(overrides), lattice=lattice))


with safe_import():
    import macromol.backends  # noqa: F401  (registers every back end whose package is present)
