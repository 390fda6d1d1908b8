"""Device blocks and the substation as components of the model (build, start, read)."""
