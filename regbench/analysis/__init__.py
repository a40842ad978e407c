"""Analyses of data: ``realism`` compares the scans of one dataset with another's (``regbench analyze realism``)."""
