"""``regbench sweep``: a grid of runs (methods x splits x perturbation axes x seeds) from one TOML file, each cell
exactly a ``regbench run``, on the local process pool or on Ray."""
