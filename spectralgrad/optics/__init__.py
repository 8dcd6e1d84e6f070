"""Optics: dielectrics (index models, Fresnel, refraction)."""
