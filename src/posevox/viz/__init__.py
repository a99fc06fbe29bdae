"""posevox.viz."""
