"""GeoTransformer (Qin et al., CVPR 2022): ``method.py`` (registry method and config; no torch at import) and
``model.py`` (point-to-node partition, geometric structure embedding, geometric transformer, matching, losses)."""
