"""Prepare: a corpus as distributed → staged inputs → normalised, aligned, checksummed shards."""
