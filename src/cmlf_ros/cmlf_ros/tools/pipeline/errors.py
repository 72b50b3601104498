"""The pipeline's configuration error."""
from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(Exception):
    """The pipeline YAML (or an option) is wrong, or names an executable that is not there;
    the message says where."""
