"""The built-in LiDAR simulator: procedural cities, a spinning 64-beam sensor and an ego drive.

    scene.py       materials, terrain relief, street grid, the Scene
    layout.py      the static city (ground, buildings, trees, poles, parked cars)
    agents.py      moving vehicles and pedestrians
    trajectory.py  the ego route and speed profile -> world <- LiDAR poses
    sensor.py      HDL-64E-like beams, Open3D ray casting, noise, dropouts, intensity
    generate.py    sequences -> KITTI-layout cache, written atomically
    dataset.py     SimDataset (the ``sim`` dataset)
"""

from .dataset import SimDataset
from .params import SimParams

__all__ = ["SimDataset", "SimParams"]
