"""Benchmarks of the companion pipeline (``dino-explorer bench-speed``); see docs/performance.md."""
