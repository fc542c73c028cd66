"""How programs run: XLA flags, the on-disk program cache, devices and lane
compaction."""
