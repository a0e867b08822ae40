"""The FaceXHuBERT reference model, its trainer, predictor and evaluator (installed as ``fxh_model``).

Needs the ``model`` extra (torch, transformers, safetensors, matplotlib); ``fxh-eval``'s surface
distance also needs open3d, and its reference implementation pymeshlab (the ``eval`` extra).
"""
