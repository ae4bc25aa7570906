"""The verification checks that exist so far: each measures figures and gives a verdict."""
from __future__ import annotations

import json

import pytest

from macromol.cli import main
from macromol.verification.checks import continuum, equilibrium, stability
from macromol.verification.records import VerifyOptions


def test_equilibrium_passes_on_the_rest_lattices():
    recs = equilibrium(VerifyOptions(lattices=("16", "63")))
    assert len(recs) == 8 and all(r.verdict == "pass" for r in recs)
    assert max(r.figures["max_net_force_rel"] for r in recs) < 1e-14


def test_stability_verdicts_separate_mechanisms_from_stable_lattices():
    recs = [r for r in stability(VerifyOptions(lattices=("16",))) if r.check == "stability"]
    by = {(r.case["range"], r.case["p"], r.case["s"]): r for r in recs}
    # p = 0: the six rigid-body modes only; p ≥ 1 kills the nearest-neighbour bond: the
    # 2×2 cross-section of the 16 lattice then has three mechanisms (R = 2) — measured
    assert by[(2, 0, 0.75)].verdict == "stable" and by[(2, 0, 0.75)].figures["zero_modes"] == 6
    assert by[(2, 1, 0.75)].verdict == "marginal" and by[(2, 1, 0.75)].figures["extra_zero_modes"] == 3
    assert by[(3, 1, 0.75)].verdict == "stable"  # the medium range adds the bonds back
    assert all(r.figures["negative_modes"] == 0 for r in recs)


def test_the_papers_root_stiffness_claim_is_measured_false():
    recs = [r for r in stability(VerifyOptions(lattices=())) if r.check == "root-stiffness"]
    short = [r for r in recs if r.case["range"] == 2]
    assert short and all(r.verdict == "claim-false" for r in short)  # F′(2l) = 0 at the cutoff
    # medium range with p = 0: 2l is no longer the cutoff and all four are positive
    assert all(r.verdict == "claim-true" for r in recs if r.case["range"] == 3 and r.case["p"] == 0)
    p0 = next(r for r in recs if r.case == {"range": 2, "p": 0, "s": 0.75})
    assert p0.figures["dphi_at_l"] == pytest.approx(0.03117, rel=1e-3)
    assert abs(p0.figures["dphi_at_l_sqrt4"]) < 1e-12


def test_continuum_ratio_falls_towards_one():
    recs = continuum(VerifyOptions())
    ratios = [r.figures["ratio"] for r in recs if "ratio" in r.figures]
    assert ratios == sorted(ratios, reverse=True) and ratios[0] > ratios[-1] > 1.0
    final = recs[-1]
    assert final.verdict == "pass" and abs(final.figures["ratio_extrapolated"] - 1.0) < 0.1


def test_verify_cli_json_and_exit_status(capsys):
    code = main(["verify", "equilibrium", "--lattice", "16", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and {"check", "case", "figures", "verdict"} <= set(out[0])
    assert main(["verify", "no-such-check"]) == 2  # a clear error, not a silent pass
