"""The tracking law of Hu & Wang (2011) and its baselines: pure math, no I/O, no clocks, no CAN."""

from controller_service.law.types import ControlOutput, Measurement, ReferenceSample, TrackingController

__all__ = ["ControlOutput", "Measurement", "ReferenceSample", "TrackingController"]
