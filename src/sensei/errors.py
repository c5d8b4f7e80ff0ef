"""Errors a user can act on. The CLI prints them as one line and exits with status 2."""


class SenseiError(Exception):
    """Base class for errors whose message tells the user what to change."""


class ConfigError(SenseiError):
    """An unknown config key, a bad value or an unknown preset."""


class EnvError(SenseiError):
    """An unknown environment id or a missing optional dependency."""


def did_you_mean(name: str, choices, cutoff: float = 0.6, prefix: str = "") -> str:
    """``"; did you mean 'x'?"`` for the closest of ``choices`` to ``name`` (shown as ``prefix + x``),
    or ``""`` when none is close."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1, cutoff=cutoff)
    return f"; did you mean {prefix + close[0]!r}?" if close else ""
