"""What the property tests share: their settings and the one rule they all check."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

EXAMPLES = int(os.environ.get("SG_PROPERTY_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])  # fmt: skip


def valid_or_value_error(fn, *args, **kwargs):
    """fn's result, or None for the documented ValueError (MessageError is one); any other
    exception propagates and fails the test."""
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        assert str(exc), f"{type(exc).__name__} without a reason"
        return None
