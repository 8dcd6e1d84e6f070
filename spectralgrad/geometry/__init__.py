"""Geometry: primitive shapes and mesh I/O, transforms, per-triangle texture layout, the
world's triangle arrays.
"""
