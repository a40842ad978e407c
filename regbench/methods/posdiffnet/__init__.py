"""PosDiffNet (She et al., AAAI 2024): point-cloud registration with Beltrami neural diffusion.

Importing this package, its ``config`` or its ``method`` module loads no heavy library: torch and torchdiffeq are
imported by the modules that build and run the network, which the method loads on its first ``register``.

    config.py          presets (paper, reference, mini) and the typed configuration
    window.py          window features: DGCNN (nn/edgeconv.py) + DCP-style self / cross attention
    graph_learners.py  the graph learner of the diffusion: EdgeConv, GAT, attention-kNN, Point-PN
    ode.py             the neural-ODE wrapper over torchdiffeq
    beltrami.py        Beltrami neural diffusion with positional rewiring
    transformer.py     the feature-position transformer as a neural ODE
    model.py           the assembled network with its ablation switches
    checkpoint.py      save / load (weights_only) with a configuration check
    method.py          the registry's Method classes (the ablations generated from config.VARIANTS)
    analysis.py        clean-vs-noisy feature distances (``regbench analyze features``)

The building blocks it shares with GeoTransformer and DCP are in :mod:`regbench.methods.nn`.
"""
