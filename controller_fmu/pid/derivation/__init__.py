"""Design-time derivations (not bundled into FMUs)."""
