"""The paper's robustness argument for diffusion: how far noise moves the features, with and without each module.

For each scan, the clean cloud and a noisy copy (N(0, sigma^2) on every coordinate, the ``gaussian``
perturbation of sim-noise) go through the same network; every node of the noisy cloud is paired with the nearest
node of the clean cloud at its level (noise changes the voxels, so the nodes are not the same), and the
*normalised feature distance* of the pair is ||f / ||f|| - g / ||g|| || (in [0, 2]). The modules compared (the
paper's two figures):

- Beltrami diffusion (``posdiffnet``): the features entering the diffusion ("without") against those leaving it
  ("with"), at the patch and at the point level;
- the transformer: ``posdiffnet``'s neural-ODE transformer ("with ODE") against ``posdiffnet-nodiff``'s discrete
  layers ("without ODE"; that twin also lacks the diffusion, it is the shipped network without both).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# (figure, module, variant, method, tap): one distribution each
SERIES = (
    ("beltrami", "patch", "without diffusion", "posdiffnet", "patch_in"),
    ("beltrami", "patch", "with diffusion", "posdiffnet", "patch_diffused"),
    ("beltrami", "point", "without diffusion", "posdiffnet", "point_in"),
    ("beltrami", "point", "with diffusion", "posdiffnet", "point_out"),
    ("transformer", "patch", "without ODE", "posdiffnet-nodiff", "patch_out"),
    ("transformer", "patch", "with ODE", "posdiffnet", "patch_out"),
)


@dataclass
class Distances:
    """The normalised feature distances of one series at one noise level (one value per noisy node)."""

    figure: str
    module: str
    variant: str
    method: str
    sigma: float
    values: np.ndarray


def normalised_distance(clean: np.ndarray, clean_xyz: np.ndarray, noisy: np.ndarray, noisy_xyz: np.ndarray
                        ) -> np.ndarray:
    """Per noisy node: the distance of its L2-normalised feature to that of its nearest clean node."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(clean_xyz).query(noisy_xyz)
    a = clean[nearest] / np.maximum(np.linalg.norm(clean[nearest], axis=1, keepdims=True), 1e-12)
    b = noisy / np.maximum(np.linalg.norm(noisy, axis=1, keepdims=True), 1e-12)
    return np.linalg.norm(a - b, axis=1)


def tap_features(method, cloud: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The source-side module features of ``cloud`` (registered against itself) and their node positions."""
    import torch

    from ..nn.batch import make_batch

    src, tgt, _, _ = method._prepare(cloud, cloud)
    model = method.model
    taps: dict = {}
    with torch.inference_mode():
        model.encode(make_batch(src, tgt, method.config, next(model.parameters()).device), taps)
    feats = {k: v.detach().cpu().numpy().astype(np.float64) for k, v in taps.items()}
    xyz = {k: src.patches if k.startswith("patch") else src.points[model.fine] for k in feats}
    return feats, xyz


def feature_distances(methods: dict, scans: list[np.ndarray], sigmas: list[float], seed: int = 0,
                      progress: Callable[[int, int], None] | None = None) -> list[Distances]:
    """The distributions of :data:`SERIES` for every noise level, pooled over ``scans``.

    Args:
        methods: built methods by registry name (``posdiffnet``, ``posdiffnet-nodiff``).
        scans: (N, 3) clean clouds.
        sigmas: noise standard deviations in metres.
        seed: the noise's seed (scan k at level sigma_j draws from ``[seed, j, k]``).
        progress: ``progress(done, total)`` after each forward pass (methods x scans x (1 + noise levels)).
    """
    out: list[Distances] = []
    total, done = len(methods) * len(scans) * (1 + len(sigmas)), 0

    def tapped(method, scan: np.ndarray):
        nonlocal done
        features = tap_features(method, scan)
        done += 1
        if progress is not None:
            progress(done, total)
        return features

    clean = {name: [tapped(m, scan) for scan in scans] for name, m in methods.items()}
    for j, sigma in enumerate(sigmas):
        noisy_scans = [scan + np.random.default_rng([seed, j, k]).normal(0.0, sigma, scan.shape)
                       for k, scan in enumerate(scans)]
        noisy = {name: [tapped(m, scan) for scan in noisy_scans] for name, m in methods.items()}
        for figure, module, variant, name, tap in SERIES:
            values = [normalised_distance(c[0][tap], c[1][tap], n[0][tap], n[1][tap])
                      for c, n in zip(clean[name], noisy[name])]
            out.append(Distances(figure, module, variant, name, sigma, np.concatenate(values)))
    return out
