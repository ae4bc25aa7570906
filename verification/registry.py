"""The verification catalogue: every check by name, in the order ``macromol verify`` runs them.

Built once, here, from the modules that define the checks (each exports its own
``*_CHECKS`` dict and imports none of the others): :mod:`.checks` (no runs),
:mod:`.dynamics` (energy, convergence, agreement, extremes), :mod:`.plasticity`,
:mod:`.staircase` (the yielding laws slider and staircase) and :mod:`.claims`.
"""
from __future__ import annotations

from .checks import STATIC_CHECKS
from .claims import CLAIMS_CHECKS
from .dynamics import DYNAMIC_CHECKS
from .plasticity import PLASTICITY_CHECKS
from .staircase import STAIRCASE_CHECKS

__all__ = ["CHECKS", "OPT_IN", "ORDER"]

#: the order of ``macromol verify all`` and of ``CHECKS``
ORDER = ("equilibrium", "stability", "energy", "convergence", "agreement", "continuum", "extremes", "plasticity", "slider",
         "staircase", "claims")

_ALL = {**STATIC_CHECKS, **DYNAMIC_CHECKS, **PLASTICITY_CHECKS, **STAIRCASE_CHECKS, **CLAIMS_CHECKS}
#: check name → ``check(options) -> list[Record]``
CHECKS = {name: _ALL[name] for name in ORDER}

#: checks that run only when named (or with ``all``): ``macromol verify`` alone runs the seven
#: others in a few minutes; the plasticity map is a measurement campaign of its own
OPT_IN = ("plasticity", "slider", "staircase", "claims")
