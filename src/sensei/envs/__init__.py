"""Environments under one contract (see :mod:`sensei.envs.base`).

``make_env("family:name")`` builds one, ``env_factory`` gives a picklable constructor for
subprocess vector envs, ``list_envs()`` says which families and ids work here, and every env
subclasses :class:`ContractEnv`.
"""

from sensei.envs.base import ContractEnv, FamilyInfo, env_factory, list_envs, make_env

__all__ = ["ContractEnv", "FamilyInfo", "env_factory", "list_envs", "make_env"]
