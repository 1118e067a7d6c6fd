"""The DETR3D decoder with feature-map, location and query priors (paper, Sec. II-III)."""
