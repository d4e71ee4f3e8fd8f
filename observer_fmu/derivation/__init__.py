"""Design-time code generation (not bundled into FMUs)."""
