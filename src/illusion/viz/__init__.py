"""Figures, animations and reports (matplotlib is imported here, never by the core)."""
