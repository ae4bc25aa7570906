"""Energy ledger of a run (DESIGN §2):

``W_driven = ΔKE + ΔU_pair + ΔU_contact + ΔU_spring + ΔU_gravity + D_pair + D_contact
+ D_friction + D_grip + residual``. Stored energies are state functions (the exact pair
potential included); works and dissipations are time integrals of the rates, accumulated by
the trapezoidal rule between the instants a back end reports. The residual relative to the
driven work is a verification figure; for HHT it contains the method's own dissipation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .model import DISSIPATION_TERMS, ENERGY_TERMS

__all__ = ["EnergyLedger", "LEDGER_COLUMNS"]

LEDGER_COLUMNS = (
    ["W_driven"]
    + [f"U_{t}" if t != "kinetic" else "KE" for t in ENERGY_TERMS]
    + [f"D_{t}" for t in DISSIPATION_TERMS]
    + ["residual"]
)


def _energy_key(t):
    return "KE" if t == "kinetic" else f"U_{t}"


@dataclass
class EnergyLedger:
    """Accumulates the ledger from (t, energies, rates) reports, in time order.

    ``add(t, energy, rates)`` takes the dicts of :class:`~macromol.core.model.Evaluation`.
    ``row()`` gives the current W_driven, stored energies, integrated dissipations and residual.
    """

    t: float | None = None
    energy0: dict = field(default_factory=dict)
    energy: dict = field(default_factory=dict)
    rates: dict = field(default_factory=dict)
    work: dict = field(default_factory=lambda: {"driven_power": 0.0, **{t: 0.0 for t in DISSIPATION_TERMS}})

    def add(self, t: float, energy: dict, rates: dict) -> None:
        if self.t is None:
            self.energy0 = dict(energy)
        else:
            h = t - self.t
            for key in self.work:
                self.work[key] += 0.5 * h * (self.rates[key] + rates[key])
        self.t, self.energy, self.rates = t, dict(energy), dict(rates)

    def row(self) -> dict:
        out = {"W_driven": self.work["driven_power"]}
        stored = 0.0
        for t in ENERGY_TERMS:
            delta = self.energy.get(t, 0.0) - self.energy0.get(t, 0.0)
            out[_energy_key(t)] = self.energy.get(t, 0.0)
            stored += delta
        diss = 0.0
        for t in DISSIPATION_TERMS:
            out[f"D_{t}"] = self.work[t]
            diss += self.work[t]
        out["residual"] = out["W_driven"] - stored - diss
        return out

    def relative_residual(self) -> float:
        """|residual| / max(|W_driven|, total dissipation, tiny): the verification figure."""
        r = self.row()
        scale = max(abs(r["W_driven"]), sum(r[f"D_{t}"] for t in DISSIPATION_TERMS), 1e-300)
        return abs(r["residual"]) / scale
