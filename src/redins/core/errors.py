"""Exceptions with messages that name what was wrong (file, key/column, reason)."""


class RedinsError(Exception):
    """Base class of all errors redins reports to a user."""


class ConfigError(RedinsError):
    """An invalid configuration file (TOML scenario, preset, sidecar, calibration)."""


class LogFormatError(RedinsError):
    """A malformed sensor log (CSV/Parquet/ULog/DataFlash)."""
