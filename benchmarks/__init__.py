"""asv benchmarks (scipy layout)."""
