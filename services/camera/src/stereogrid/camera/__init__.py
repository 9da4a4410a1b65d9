"""stereogrid camera service."""
