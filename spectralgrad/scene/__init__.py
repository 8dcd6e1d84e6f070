"""Scenes: loading a config into structure, data and params; checks and warnings; aiming
beams.
"""
