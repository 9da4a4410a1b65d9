"""Property tests: a bounded number of examples each in `make test` (SG_PROPERTY_EXAMPLES raises
it for a longer run, e.g. SG_PROPERTY_EXAMPLES=2000), derandomized so that a run is repeatable.

The kernels' bounds: NUMBA_BOUNDSCHECK=1 NUMBA_CACHE_DIR=$(mktemp -d) SG_PROPERTY_EXAMPLES=150
.venv/bin/python -m pytest tests/properties (every kernel compiled again with bounds checks; an
index outside an array is then an IndexError, which fails the test)."""
