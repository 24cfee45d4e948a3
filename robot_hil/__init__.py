"""Hardware-in-the-loop rig: the plant FMU as motor drivers, the controller service, over CAN."""
