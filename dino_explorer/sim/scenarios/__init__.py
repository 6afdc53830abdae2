"""Packaged scenario files for ``dino-explorer sim world`` (``default.toml``)."""
