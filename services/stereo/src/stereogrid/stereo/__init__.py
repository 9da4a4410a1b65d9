"""stereogrid stereo service."""
