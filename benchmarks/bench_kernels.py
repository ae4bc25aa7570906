"""Pair-force kernel: time of one force evaluation and ns per pair-list entry."""
from __future__ import annotations

import numpy as np

from .common import Benchmark, build_model
from .kernel_speed import ns_per_pair_entry


class PairForce(Benchmark):
    """One evaluation of the compiled generalised force (pairs, no energy) on a perturbed lattice."""

    params = [["16", "63", "160", "28x10x10"]]
    param_names = ["lattice"]

    def setup(self, lattice):
        from macromol.backends.kernels import CompiledModel

        self.cm = CompiledModel(build_model(lattice, "clamped-torsion"))
        m = self.cm.model
        rng = np.random.default_rng(0)
        q, v = m.initial_state()
        self.q = q.copy()
        self.q[: 3 * self.cm.n_free] += 0.05 * m.skin * rng.uniform(-1.0, 1.0, 3 * self.cm.n_free)
        self.v = 1e-3 * rng.standard_normal(len(v))
        self.theta = float(m.controller.theta_start)
        # compile this specialisation and place the neighbour list outside the timing
        self.cm.forces(self.q, self.v, self.theta, 0.0, with_energy=False)

    def time_force_evaluation(self, lattice):
        self.cm.forces(self.q, self.v, self.theta, 0.0, with_energy=False)

    def track_ns_per_pair(self, lattice):
        return ns_per_pair_entry(self.cm, repeats=5)

    track_ns_per_pair.unit = "ns"
