"""The plant of Hu & Wang (2011) as a pure-Python model and an FMI 2.0 co-simulation FMU."""
