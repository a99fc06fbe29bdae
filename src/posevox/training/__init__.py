"""posevox.training."""
