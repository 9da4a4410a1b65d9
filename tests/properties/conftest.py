"""Property tests: a bounded number of examples each in `make test` (SG_PROPERTY_EXAMPLES raises
it for a longer run, e.g. SG_PROPERTY_EXAMPLES=2000), derandomized so that a run is repeatable."""
