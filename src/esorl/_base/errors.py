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


class OutputError(ConfigError, OSError):
    """An output that cannot be written: a full disk, a read-only folder, an output folder that
    another esorl process is writing. The message names the path and the system's reason; what
    was written before stays whole (every file is renamed into place complete, ``summary.json``
    last), and nothing claims success."""


class MissingExtraError(ConfigError, ImportError):
    """An optional part of esorl that is not installed; the message names the extra and its
    ``pip install 'esorl[...]'`` line."""
