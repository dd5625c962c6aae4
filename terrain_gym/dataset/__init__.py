"""Synthetic labelled terrain audio: the dataset generator, its shard format and loaders."""
