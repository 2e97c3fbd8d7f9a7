"""Config keys of the HIL harness (scenario sections)."""
from host.config import Key

KEYS: list[Key] = []
