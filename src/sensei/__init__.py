"""sensei: semantic exploration guided by foundation models (SENSEI, ICML 2025)."""

__version__ = "0.1.0"
