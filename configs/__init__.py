"""Hydra configuration of the jaxtoss apps; installed as ``jaxtoss.configs``."""
