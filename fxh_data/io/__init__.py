"""Codecs and safe readers: BIWI ``.vl`` frames, meshes, audio, tar/tgz streams."""
