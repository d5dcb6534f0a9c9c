"""Pipelines: volumes and contour sets in, filled volumes and contour sets out."""
