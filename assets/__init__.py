"""Robot descriptions and trained models shipped with jaxtoss; installed as ``jaxtoss.assets``."""
