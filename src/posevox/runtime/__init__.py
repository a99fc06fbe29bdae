"""posevox.runtime."""
