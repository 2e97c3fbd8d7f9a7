"""The two errors every command turns into one line and exit status 2 (README, Exit status)."""
from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration file, key or value; the message names the key."""


class UsageError(Exception):
    """A user error other than config (a bad option, file or URL): one line, exit 2."""
