"""Evaluation: the metrics, the exact surface distance, and fxh-eval."""
