"""posevox.nets."""
