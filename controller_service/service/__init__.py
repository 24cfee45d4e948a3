"""Controller service: the tracking law running on the robot over CAN."""
