"""Pure signal processing: passage files to sleeper displacement, axles and indicators.

Imports numpy and scipy only (an import-linter contract in pyproject.toml enforces it).
"""
