"""PosDiffNet (She et al., AAAI 2024): point-cloud registration with Beltrami neural diffusion.

Importing this package, its ``config`` or its ``method`` module loads no heavy library: torch and torchdiffeq are
imported by the modules that build and run the network, which the method loads on its first ``register``.

    config.py          presets (paper, reference, mini) and the typed configuration
    preprocess.py      voxel pyramid and neighbourhoods on the CPU (scipy KD-tree), cached per scan
    supervision.py     ground-truth patch / window overlaps for the losses
    batch.py           pyramids as tensors, pairs with their ground truth
    graph.py           kNN graphs and neighbour gathers
    kpconv.py          KPConv-FPN backbone in plain torch
    window.py          window features: DGCNN + DCP-style self / cross attention
    graph_learners.py  the graph learner of the diffusion: EdgeConv, GAT, attention-kNN, Point-PN
    ode.py             the neural-ODE wrapper over torchdiffeq
    beltrami.py        Beltrami neural diffusion with positional rewiring
    transformer.py     the feature-position transformer as a neural ODE
    geometric.py       GeoTransformer's geometric structure embedding and attention (ablation rows)
    matching.py        hierarchical matching: windows -> patches -> points (Sinkhorn)
    registration.py    weighted SVD (Kabsch) and local-to-global registration
    losses.py          overlap-aware circle loss, Sinkhorn NLL, learnable balancing
    model.py           the assembled network with its ablation switches
    checkpoint.py      save / load (weights_only) with a configuration check
    method.py          the registry's Method classes (the ablations generated from config.VARIANTS)
    analysis.py        clean-vs-noisy feature distances (``regbench analyze features``)
"""
