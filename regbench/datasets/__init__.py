"""Datasets (frames with poses), pair protocols and named splits."""
