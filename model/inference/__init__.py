"""Inference: offline prediction of a recording, and streaming."""
