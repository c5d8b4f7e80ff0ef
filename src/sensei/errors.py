"""Errors a user can act on. The CLI prints them as one line and exits with status 2."""


class SenseiError(Exception):
    """Base class for errors whose message tells the user what to change."""


class ConfigError(SenseiError):
    """An unknown config key, a bad value or an unknown preset."""


class EnvError(SenseiError):
    """An unknown environment id or a missing optional dependency."""
