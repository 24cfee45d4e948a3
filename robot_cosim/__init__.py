"""Co-simulation: the tracking law as an FMI 2.0 co-simulation FMU, the closed loop as an SSP package, and its masters."""
