"""Metrics: the contract a metric implements (:mod:`.contract`), the error maths of both conventions of the field
(:mod:`.pose_error`), the built-in metrics and the indoor (3DMatch) recall (:mod:`.indoor`).

:data:`BUILTINS` declares the built-in metrics as a plugin package declares its own (name -> ``module:Class``,
imported on first use by :mod:`regbench.registry`); their order is that of ``summary.json``'s sections and of a
report's tables.
"""

BUILTINS = {
    "paper": "regbench.metrics.builtin:Paper",
    "isotropic": "regbench.metrics.builtin:Isotropic",
    "recall": "regbench.metrics.builtin:Recall",
    "compute": "regbench.metrics.builtin:Compute",
    "indoor": "regbench.metrics.indoor:IndoorRecall",
}
