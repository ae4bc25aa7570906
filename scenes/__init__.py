"""Bundled scene files (TOML); this package exists so that they ship as package data."""
