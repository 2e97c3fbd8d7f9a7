"""The errors every command turns into one line: ConfigError and UsageError exit 2, Failure exit 1
(README, Exit status)."""
from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration file, key or value; the message names the key."""


class UsageError(Exception):
    """A user error other than config (a bad option, file or URL): one line, exit 2."""


class Failure(Exception):
    """A runtime failure (a device that cannot be reached, a run that cannot finish): one line, exit 1."""
