"""Shared pytest configuration: hypothesis profiles.

Profiles
--------
ci  : deterministic (derandomize), 50 examples, no deadline, print the reproduction blob.
dev : 25 random examples, no deadline (the default for local runs; random even under CI=1).

The profile is taken from ``HYPOTHESIS_PROFILE``; when it is unset and ``CI`` is set, "ci".
"""
from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None, print_blob=True)
settings.register_profile("dev", max_examples=25, deadline=None, derandomize=False)


def _profile_name() -> str:
    name = os.environ.get("HYPOTHESIS_PROFILE")
    if name:
        return name
    return "ci" if os.environ.get("CI") else "dev"


settings.load_profile(_profile_name())
