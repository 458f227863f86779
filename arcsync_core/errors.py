"""The one error hierarchy of arcsync.

Every error a caller can act on derives from :class:`ArcsyncError`.  The server maps these to
HTTP status codes in one place; the CLI maps them to exit code 2.
"""

from __future__ import annotations


class ArcsyncError(Exception):
    """Base class of every error arcsync raises on purpose."""


class ParameterError(ArcsyncError, ValueError):
    """A parameter is outside its bound: the message names the field, the value and the bound."""


class ConfigError(ArcsyncError, ValueError):
    """A configuration file is invalid: the message names the YAML path, the value and the bound."""
