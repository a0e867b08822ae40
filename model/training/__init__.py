"""Training: the trainer, its loss, and training under torchrun."""
