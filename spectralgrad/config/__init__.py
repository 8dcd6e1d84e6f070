"""The config: the schema table of every key's type, unit, default and bounds
(`schema`), a scene config validated with it (`validate`), dotted paths
(`paths`), and the schema's rules on values given through the API (`checks`).
"""
