"""Geometry: meshes (primitives and mesh files), transforms (placement, normals, areas),
per-triangle texture layout, the world's triangle arrays.
"""
