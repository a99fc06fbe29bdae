"""posevox.data."""
