"""CAN frame protocol between the controller and the motor drivers, defined by one DBC file."""
