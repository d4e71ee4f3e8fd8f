"""Interoperability: the scenarios and FMUs in other FMI tools (SSP, libcosim, cross-check)."""
