"""Suite-wide settings.

Hypothesis runs derandomized by default, so CI sees the same examples on every
run and a failure is reproducible from the test's name alone. To explore new
inputs locally: ``HYPOTHESIS_PROFILE=explore .venv/bin/pytest -q tests/test_fuzz_*.py``.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=2000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
