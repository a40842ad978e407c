"""Perturbations: pure, seeded functions (pair, rng) -> pair that record what they did.

:data:`BUILTINS` declares the built-in perturbations as a plugin package declares its own (name ->
``module:Class``, imported on first use by :mod:`regbench.registry`).
"""

BUILTINS = {
    "gaussian": "regbench.perturbations.noise:Gaussian",
    "se3": "regbench.perturbations.synthetic_se3:SyntheticSE3",
    "rain": "regbench.perturbations.weather:Rain",
    "snow": "regbench.perturbations.weather:Snow",
    "fog": "regbench.perturbations.weather:Fog",
    "outliers": "regbench.perturbations.clutter:Outliers",
    "dropout": "regbench.perturbations.sampling:Dropout",
    "subsample": "regbench.perturbations.sampling:Subsample",
    "crop": "regbench.perturbations.sampling:Crop",
}
