"""Shared pytest configuration: hypothesis profiles, and a guard that tests write only to
temporary folders (issue 21: the suite left an empty ``runs/bench/work-precision/`` in the checkout).

Profiles
--------
ci  : deterministic (derandomize), 50 examples, no deadline, print the reproduction blob.
dev : 25 random examples, no deadline (the default for local runs; random even under CI=1).

The profile is taken from ``HYPOTHESIS_PROFILE``; when it is unset and ``CI`` is set, "ci".
"""
from __future__ import annotations

import os
from pathlib import Path

# one BLAS thread, as the CLI and the benchmarks use: on a shared 2-core machine a threaded
# OpenBLAS factorised scipy's 199×199 stick-law iteration matrix 140× slower (188 ms vs
# 1.35 ms); set before numpy is first imported (the plugins loaded before this file do not)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None, print_blob=True)
settings.register_profile("dev", max_examples=25, deadline=None, derandomize=False)


def _profile_name() -> str:
    name = os.environ.get("HYPOTHESIS_PROFILE")
    if name:
        return name
    return "ci" if os.environ.get("CI") else "dev"


settings.load_profile(_profile_name())


#: the checkout; what the tests may create in it (caches of the tools themselves)
_ROOT = Path(__file__).resolve().parents[1]
_ALLOWED = {".pytest_cache", ".hypothesis", "__pycache__", ".git"}


def _checkout_entries() -> set:
    """Top-level entries of the checkout, and everything under ``runs/`` (the default outputs)."""
    out = {p.name for p in _ROOT.iterdir() if p.name not in _ALLOWED and not p.name.endswith(".egg-info")}
    runs = _ROOT / "runs"
    if runs.is_dir():
        out |= {str(p.relative_to(_ROOT)) for p in runs.rglob("*")}
    return out


@pytest.fixture(autouse=True)
def _writes_only_to_temporary_folders(request):
    """Fail the test that leaves a new file or folder in the checkout (its default output folders)."""
    before = _checkout_entries()
    yield
    new = sorted(_checkout_entries() - before)
    if new:
        raise AssertionError(f"{request.node.nodeid} left {', '.join(new)} in the checkout {_ROOT}: "
                             f"tests write only to temporary folders (tmp_path, monkeypatch.chdir)")
