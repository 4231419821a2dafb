"""The controller service: the adaptive admittance behind the approved power valves, and its IK."""
