"""The render passes: lightmap (direct light into textures), beams (dispersed rays splatted
into them), camera (the view from them), and their composition.
"""
