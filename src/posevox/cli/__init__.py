"""posevox.cli."""
