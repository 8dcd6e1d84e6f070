"""Scenes: the static structure (`structure`), loading a config in named steps
(`load`), physical and memory checks (`checks`), warnings (`diagnostics`), the
text of `spectralgrad info` (`describe`), and aiming beams (`aim`).
"""
