"""Environments under one contract (see :mod:`sensei.envs.base`).

``make_env("family:name")`` builds one, ``env_factory`` gives a picklable constructor for
subprocess vector envs, ``list_envs()`` says which families and ids work here, and every env
subclasses :class:`ContractEnv`.
"""

from sensei.lazy import lazy_getattr

__all__ = ["ContractEnv", "FamilyInfo", "env_factory", "list_envs", "make_env"]

# Imported on first use: `sensei envs --help` loads no gymnasium.
__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, "sensei.envs.base"))
