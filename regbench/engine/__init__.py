"""Where pairs are evaluated: the runner (one run), the local process pool and its workers, the fork server they
are forked from, the worker limits, and the sweep engines behind one protocol (:mod:`.base`).

:data:`BUILTINS` declares the built-in sweep engines as a plugin package declares its own (entry-point group
``regbench.engines``): name -> ``module:Class``, imported on first use.
"""

BUILTINS = {
    "local": "regbench.engine.local:LocalEngine",
    "ray": "regbench.engine.ray_engine:RayEngine",
}
