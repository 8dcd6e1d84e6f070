"""Spectra: the wavelength grid, binning and parsing (`spectrum`), measured data
files and colour-science (`tables`), observers and camera responses
(`observer`), fluorescence, folding materials to bins (`materials`) and the
exact fold of direct light (`direct`).
"""
