"""Shared test configuration: hypothesis profiles and helpers.

Profiles: ``dev`` (default locally, quick), ``ci`` (derandomized, sized for the CI budget; our
own, loaded whenever CI is set, so hypothesis' built-in ``ci`` profile never applies) and
``thorough`` (thousands of examples; ``make verify``). Choose with HYPOTHESIS_PROFILE.
"""

from __future__ import annotations

import os
from pathlib import Path

from hypothesis import HealthCheck, settings

_COMMON = {
    "deadline": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large],
    "print_blob": True,
}
settings.register_profile("dev", max_examples=25, **_COMMON)
settings.register_profile("ci", max_examples=150, derandomize=True, **_COMMON)
settings.register_profile("thorough", max_examples=2000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REGRESSIONS = Path(__file__).resolve().parent / "regressions"
