"""The supervisor service: the authoritative tank, the approved limits, the checks and the veto."""
