"""Ray casting: triangle intersection, the cluster hierarchy that culls it, batched casts."""
