"""Reports of a run: per-phase metrics and figures."""
