"""The robot service: the 500 Hz clock, speedj and the stops, over the stand-in or a real UR10e."""
