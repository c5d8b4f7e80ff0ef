"""Environments under one contract (see :mod:`sensei.envs.base`).

``make_env("family:name")`` builds one, ``env_factory`` gives a picklable constructor for
subprocess vector envs, ``list_envs()`` says which families and ids work here, and every env
subclasses :class:`ContractEnv`.
"""

__all__ = ["ContractEnv", "FamilyInfo", "env_factory", "list_envs", "make_env"]


def __getattr__(name: str):  # imported on first use: `sensei envs --help` loads no gymnasium
    if name in __all__:
        from sensei.envs import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
