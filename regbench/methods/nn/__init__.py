"""The learned building blocks that PosDiffNet, GeoTransformer and DCP share (plain torch; importing this package
loads nothing heavy, each module imports torch itself).

    pyramid.py         voxel pyramid and neighbourhoods on the CPU (scipy KD-tree), cached per scan
    supervision.py     ground-truth patch / window overlaps for the losses
    batch.py           pyramids as tensors, pairs with their ground truth
    graph.py           shape checks, kNN graphs and neighbour gathers
    kpconv.py          KPConv-FPN backbone
    edgeconv.py        edge convolution / DGCNN (DCP's embedding, PosDiffNet's windows)
    geometric.py       GeoTransformer's geometric structure embedding and attention
    matching.py        dual-normalised scores, top-k, Sinkhorn with a dustbin, mutual top-k
    lgr.py             weighted SVD (Kabsch) and local-to-global registration
    losses.py          overlap-aware circle loss, Sinkhorn NLL, learnable balancing
"""
