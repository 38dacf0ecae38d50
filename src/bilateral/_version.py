"""The package version (one place; imported by the package and by the results it writes)."""

__version__ = "0.1.0"
