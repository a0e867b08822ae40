"""The FaceXHuBERT reference model, its trainer, predictor and evaluator (installed as ``fxh_model``).

Needs the ``model`` extra (torch, transformers, safetensors, matplotlib); ``fxh-eval``'s surface
distance also needs numba (the ``eval`` extra).
"""
