"""The robots' models: the UR10e's published parameters and arm MJCF, kinematics and differential IK."""
