"""regbench: a benchmarking harness for point-cloud registration.

Importing the package is cheap: heavy libraries (Open3D, torch, matplotlib) are imported by the
modules that need them, so that ``regbench --help`` answers at once.
"""

__version__ = "0.1.0"
