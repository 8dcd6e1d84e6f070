"""Spectra: the wavelength grid and binning, named data, observers and camera responses,
fluorescence, folding materials to bins.
"""
