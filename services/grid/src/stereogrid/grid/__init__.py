"""stereogrid grid service."""
