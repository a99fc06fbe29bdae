"""posevox.voxels."""
