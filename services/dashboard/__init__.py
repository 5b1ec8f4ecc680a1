"""Rerun dashboard and replay (the only code that imports rerun)."""
