"""stereogrid planner service."""
