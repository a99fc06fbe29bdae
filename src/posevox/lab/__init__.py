"""posevox.lab."""
