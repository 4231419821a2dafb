"""The paper's control law, the wire format and the UR10e model: no Zenoh, no MuJoCo, no services."""
