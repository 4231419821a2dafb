"""`upaa view`: a running system, or a recording, shown live in Rerun (the optional upaa[view] extra)."""
