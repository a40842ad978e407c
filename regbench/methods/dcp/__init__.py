"""DCP-v2 (Wang & Solomon, ICCV 2019): ``method.py`` (registry method, config, input sampling; no torch at
import) and ``model.py`` (the network: DGCNN, transformer pointer, soft map, SVD head, loss)."""
