"""Motion generation (problem P3)."""
