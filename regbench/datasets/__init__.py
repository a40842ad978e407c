"""Datasets (frames with poses), pair protocols and named splits.

:data:`BUILTINS` declares the built-in datasets as a plugin package declares its own (name -> ``module:Class``,
imported on first use by :mod:`regbench.registry`).
"""

BUILTINS = {
    "sim": "regbench.datasets.sim:SimDataset",
    "kitti": "regbench.datasets.kitti:KittiDataset",
    "boreas": "regbench.datasets.boreas:BoreasDataset",
    "3dmatch": "regbench.datasets.threedmatch:ThreeDMatchDataset",
    "generic": "regbench.datasets.generic:GenericDataset",
}
