"""posevox.labelling."""
