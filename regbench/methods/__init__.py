"""Registration methods. Each module imports its heavy library inside the method, never at import time.

:data:`BUILTINS` declares the built-in methods the way a plugin package declares its own in an entry point: a name
and the ``module:Class`` it is imported from on first use (:mod:`regbench.registry` reads this table; it names no
method itself). Their order is ``regbench list methods``'s.
"""

from .base import Method, NoConfig
from .posdiffnet.config import VARIANTS, variant_name

__all__ = ["BUILTINS", "Method", "NoConfig"]

BUILTINS = {
    "identity": "regbench.methods.base:Identity",
    "icp": "regbench.methods.open3d_icp:PointToPointICP",
    "icp-p2l": "regbench.methods.open3d_icp:PointToPlaneICP",
    "gicp": "regbench.methods.open3d_icp:GeneralizedICP",
    "small-gicp": "regbench.methods.small_gicp:SmallGICP",
    "vgicp": "regbench.methods.small_gicp:SmallVGICP",
    "kiss-icp": "regbench.methods.kiss_icp:KissICP",
    "fpfh-ransac": "regbench.methods.fpfh:FpfhRansac",
    "fpfh-sc2pcr": "regbench.methods.sc2pcr:FpfhSC2PCR",
    "fpfh-mac": "regbench.methods.mac:FpfhMAC",
    "genz-icp": "regbench.methods.genz_icp:GenZICP",
    "kiss-matcher": "regbench.methods.kiss_matcher:KissMatcher",
    # the paper's full model and its ablation rows, one per entry of posdiffnet.config.VARIANTS
    **{variant_name(key): f"regbench.methods.posdiffnet.method:PosDiffNet{variant.stem}"
       for key, variant in VARIANTS.items()},
    "geotransformer": "regbench.methods.geotransformer.method:GeoTransformer",
    "dcp": "regbench.methods.dcp.method:DCP",
}
