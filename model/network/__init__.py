"""The FaceXHuBERT network: the HuBERT encoder and the GRU decoder."""
