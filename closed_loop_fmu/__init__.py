"""The closed loop as one FMU (``fmus/ClosedLoop.fmu``, ``fmus/ClosedLoopExternalReference.fmu``)."""
