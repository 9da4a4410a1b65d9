"""stereogrid localize service."""
