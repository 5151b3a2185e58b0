"""semloc: indoor place recognition from dense semantic labels."""

__version__ = "0.1.0"
