"""The prepared dataset: its file format (shards, manifest, records) and everything that reads it."""
