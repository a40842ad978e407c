"""A scene assembled: the static layout and the moving agents on one street grid and terrain. Kept apart from
:mod:`.scene` (the primitives both of them build on), so that no module of the simulator imports one that imports it.
"""

from __future__ import annotations

import numpy as np

from .agents import Agents
from .layout import lay_out_static
from .scene import Scene, StreetGrid, Terrain


def build_scene(entropy: list[int], grid: StreetGrid, terrain: Terrain,
                extent: tuple[float, float, float, float], dynamic: bool) -> Scene:
    """Lay out the static world in ``extent`` and, if ``dynamic``, its moving agents.

    Args:
        entropy: the scene's seed words; every part of the layout extends them with its own key.
        grid: the street grid the ego trajectory was planned on.
        terrain: the ground relief.
        extent: (xmin, xmax, ymin, ymax) box to fill.
        dynamic: whether to add moving vehicles and pedestrians.
    """
    static = lay_out_static(entropy, grid, terrain, extent)
    agents = Agents.random(np.random.default_rng([*entropy, 7]), grid, terrain, extent) if dynamic else None
    return Scene(terrain, grid, extent, static, agents)
