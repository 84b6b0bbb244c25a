"""Shared test configuration: the hypothesis profiles.

``default`` draws new examples on every run (not derandomised), 25 per property, so that
successive runs search the input space; a failure prints the ``@reproduce_failure`` blob that
replays it. ``HYPOTHESIS_PROFILE=thorough`` draws 300 per property.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "default",
    deadline=None,
    max_examples=25,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "thorough",
    deadline=None,
    max_examples=300,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
