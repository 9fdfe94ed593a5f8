"""The one error of the study layer: an invalid configuration, named by its field."""

from __future__ import annotations

__all__ = ["ConfigError"]


class ConfigError(ValueError):
    """An invalid study configuration; ``str(err)`` is one line naming the field."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"config error: {field}: {message}")
