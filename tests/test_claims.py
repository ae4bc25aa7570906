"""The paper's claims (verification/claims.py): the cheap claims 1–5 for real, the rest-lattice
analysis against lattices whose answer is known, and the CLI's table and JSON.

Claims 6–13 need runs; they are exercised on the report's tiny case in tests/test_report.py.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from macromol.cli import main
from macromol.verification.claims import CHEAP, CLAIMS, VERDICTS, claim_table, claims, lennard_jones, rest_lattice_analysis
from macromol.verification.registry import CHECKS, OPT_IN
from macromol.verification.records import VerifyOptions


def _spring(k):
    return (lambda xi: np.zeros_like(np.asarray(xi, dtype=float)), lambda xi: np.full_like(np.asarray(xi, dtype=float), k))


def test_nearest_neighbour_springs_make_a_mechanism():
    # a simple cubic lattice of central nearest-neighbour springs has no shear stiffness
    phi, dphi = _spring(1.0)
    out = rest_lattice_analysis((3, 2, 2), phi, dphi, 1.2)
    assert out["max_net_force"] == 0.0
    assert out["negative_modes"] == 0
    assert out["zero_modes"] > 6 and out["verdict"] == "marginal"


def test_diagonal_springs_make_it_stable():
    phi, dphi = _spring(1.0)
    out = rest_lattice_analysis((3, 2, 2), phi, dphi, 1.5)  # l and l√2 springs
    assert out["zero_modes"] == 6 and out["verdict"] == "stable"


def test_negative_bond_stiffness_is_unstable():
    phi, dphi = _spring(-1.0)
    assert rest_lattice_analysis((2, 2, 2), phi, dphi, 1.2)["verdict"] == "unstable"


def test_a_prestressed_pair_gets_its_geometric_stiffness():
    # one pair under tension T: transverse stiffness T/r (the Hessian's second term)
    T = 2.0
    out = rest_lattice_analysis((2, 1, 1), lambda xi: np.full_like(xi, T), lambda xi: np.zeros_like(xi), 1.5)
    assert out["max_net_force"] == pytest.approx(T)
    # 3 translations and the axial mode (k = 0) are free; the two transverse relative
    # motions are held by T/r alone (the pair is not in equilibrium, so they are no rotations)
    assert out["zero_modes"] == 4 and out["negative_modes"] == 0


def test_lennard_jones_minimum_at_l():
    f, k = lennard_jones(np.array([1.0, 1.5]))
    assert f[0] == 0.0 and k[0] > 0
    assert f[1] > 0  # beyond the minimum the pair attracts


@pytest.fixture(scope="module")
def cheap():
    return {r.case["claim"]: r for r in claims(VerifyOptions(lattices=("16", "63")), only=CHEAP, progress=False)}


def test_cheap_claims_have_records_of_the_contract(cheap):
    assert sorted(cheap) == list(CHEAP)
    for n, r in cheap.items():
        assert r.check == "claims"
        assert r.verdict in VERDICTS
        assert r.case["quote"] == CLAIMS[n - 1].quote and r.case["where"] and r.case["command"].startswith("macromol")
        assert r.figures["measured"]


def test_claim_1_the_roots_give_an_equilibrium(cheap):
    assert cheap[1].verdict == "confirmed"
    assert cheap[1].figures["max_net_force_rel"] < 1e-12


def test_claim_2_lennard_jones_has_no_stable_equilibrium_at_the_nodes(cheap):
    f = cheap[2].figures
    assert cheap[2].verdict == "confirmed"
    assert f["net_force_cutoff_2l"] > 0.1  # ε/l: the surface particles are pulled in
    assert f["net_force_cutoff_1p2l"] == 0.0 and f["spectrum_cutoff_1p2l"] == "marginal"


def test_claim_3_stable_but_the_fourth_stiffness_is_zero(cheap):
    f = cheap[3].figures
    assert f["spectrum_16"] == "stable" and f["spectrum_63"] == "stable"
    assert f["dphi_at_l"] > 0 and f["dphi_at_l_sqrt2"] > 0 and f["dphi_at_l_sqrt3"] > 0
    assert f["dphi_at_2l"] == 0.0  # the STEP envelope ends at 2l
    assert cheap[3].verdict == "partly"


def test_claim_3_flips_when_the_law_loses_stability():
    # p = 1 leaves extra zero modes on some s (the stability check's table); here a law with
    # odd p makes φ′(l) = 0: the verdict must leave "partly"
    r = claims(VerifyOptions(lattices=("16",), overrides=("material.p=1", "material.s=0.55")), only=(3,), progress=False)[0]
    assert r.figures["dphi_at_l"] == 0.0
    assert r.verdict in ("partly", "refuted")


def test_claim_4_midpoint_roots_are_what_makes_it_stable(cheap):
    f = cheap[4].figures
    assert cheap[4].verdict == "confirmed"
    assert f["R2_with_midpoints_roots"] == 7 and f["R3_with_midpoints_roots"] == 15
    assert f["R2_distances_only_verdict"] == "unstable" and f["R2_with_midpoints_verdict"] == "stable"
    assert f["R2_distances_only_dphi_signs"] == "+−+"


def test_claim_5_eq4_is_the_envelope_only_with_l_read_as_2l(cheap):
    f = cheap[5].figures
    assert f["max_deviation_l_read_as_2l"] < 1e-9
    assert f["max_deviation_as_printed"] > 1.0
    assert cheap[5].verdict == "partly"


def test_claims_is_an_opt_in_check():
    assert "claims" in CHECKS and "claims" in OPT_IN


def test_claim_table_has_the_columns_a_reader_needs(cheap):
    df = claim_table(list(cheap.values()))
    assert list(df.columns) == ["#", "where", "the paper says", "measured", "verdict", "why", "reproduce"]
    assert len(df) == len(CHEAP)


def test_every_claim_of_the_issue_is_listed():
    assert [c.number for c in CLAIMS] == list(range(1, 14))
    assert all(c.quote and c.where for c in CLAIMS)


def test_cli_prints_the_table_and_json(capsys):
    assert main(["verify", "claims", "--claim", "1,5", "--lattice", "16", "--cache", "none"]) == 0
    out = capsys.readouterr().out
    assert "[ 1] CONFIRMED" in out and "[ 5] PARTLY" in out and "reproduce: macromol" in out
    assert main(["verify", "claims", "--claim", "2", "--lattice", "16", "--cache", "none", "--json"]) == 0
    recs = json.loads(capsys.readouterr().out)
    assert [r["check"] for r in recs] == ["claims"] and recs[0]["case"]["claim"] == 2 and recs[0]["verdict"] == "confirmed"


@pytest.mark.parametrize("bad", ["0", "14", "x", "1,,2"])
def test_cli_rejects_a_claim_number_that_does_not_exist(bad, capsys):
    assert main(["verify", "claims", "--claim", bad, "--cache", "none"]) != 0
    err = capsys.readouterr().err
    assert "--claim" in err and bad in err and "1–13" in err
