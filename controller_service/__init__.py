"""Adaptive trajectory-tracking controller (Hu & Wang 2011) and the service that runs it over CAN."""
