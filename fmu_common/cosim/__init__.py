"""Fixed-step co-simulation of FMUs.

:mod:`.schedule` orders the calls of a step from the wiring; :mod:`.engine` runs them on a
backend: the FMI API of loaded FMUs (the master) or the FMUs' Python slaves in-process
(the ClosedLoop FMU).
"""
