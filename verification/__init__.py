"""Verification suite: checks that measure figures and return verdicts."""
