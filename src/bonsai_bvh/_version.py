"""The package version, in a module of its own (the kernel cache reads it while the package imports)."""

__version__ = "0.1.0"
