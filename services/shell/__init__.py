"""What every service process shares: the Zenoh session and its config, real-time habits, the router."""
