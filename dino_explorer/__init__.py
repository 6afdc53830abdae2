"""DINO-Explorer: one import name per file, its path under dino_explorer/ (README, "Layout")."""
