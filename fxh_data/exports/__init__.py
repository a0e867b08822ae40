"""Exports of a prepared dataset or a prediction: trainers' layouts, point caches, textures, renders, plots."""
