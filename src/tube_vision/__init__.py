"""Vision: rack detection (DBSCAN, PCA, ICP) and tube classification (torch)."""
