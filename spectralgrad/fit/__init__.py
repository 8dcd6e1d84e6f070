"""Fitting material parameters to images: the fit config, free-parameter bijections, the
solve loop and its report.
"""
