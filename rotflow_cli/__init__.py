"""rotflow: fill the missing slices of medical segmentations with rotational flows."""

__version__ = "0.1.0"
__all__ = ["__version__"]
