"""crossmon: condition monitoring for railway crossing panels."""

__version__ = "0.1.0"
