"""stereogrid calibrate service."""
