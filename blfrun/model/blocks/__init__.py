"""The closed loop's blocks: admittance (12) and saturation (13), barriers, controller, departures."""
