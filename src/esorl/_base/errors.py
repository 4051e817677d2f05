"""Typed errors of esorl.

Every error raised for bad input is a :class:`ConfigError` (a ``ValueError``) whose message names
the parameter, the value received and what was expected.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """Bad input: a parameter, a TOML key or an expression that cannot be used."""


class ExpressionError(ConfigError):
    """A plant, nominal-model, cost or basis expression that cannot be parsed safely."""


class CheckpointError(ConfigError):
    """A checkpoint that is corrupted or does not match the configuration."""
