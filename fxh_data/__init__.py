"""fxh_data: BIWI (and generic mesh-sequence) corpora → normalised, audio-aligned, checksummed shards."""

__version__ = "0.1.0"
