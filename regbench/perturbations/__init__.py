"""Perturbations: pure, seeded functions (pair, rng) -> pair that record what they did."""
