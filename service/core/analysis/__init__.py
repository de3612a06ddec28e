"""Perception analysis (METHOD.md section 2): reliability, correlations, PCA, scores, levels."""
