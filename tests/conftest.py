"""Test-wide settings: hypothesis runs derandomized in CI (same examples every run, so a
failure reproduces); set HYPOTHESIS_PROFILE=explore to search afresh."""
import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
