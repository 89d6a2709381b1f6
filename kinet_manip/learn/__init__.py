"""Training KINet: the model and its trainer, metrics, checkpoints that survive a crash, and loss curves."""
