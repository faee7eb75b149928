"""agrinav: low-cost positioning for agricultural vehicles (shared sensor front end)."""

__version__ = "0.1.0"
