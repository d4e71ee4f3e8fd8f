"""Design-time code shared by the FMU folders' derivations (not bundled into FMUs)."""
