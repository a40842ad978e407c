"""CLI commands that live in modules of their own (loaded lazily by regbench.cli)."""
