"""`upaa record`, `upaa replay` and `upaa plot`: a running system's upaa/<id>/** keys in an MCAP file.

The file opens in Foxglove as it is: one channel per key, message encoding "json" with a
"jsonschema" schema per message type (messages.json_schema), every decoded field present and
arrays as lists. Floats are written with Python's shortest round-trip repr, so a replay re-encodes
each message to the msgpack wire format bit for bit. The header's library names the upaa version;
a metadata record "upaa" holds the version, the robot id and the config hash from the services'
status replies. Chunks are small, so a file cut short (a crash, a full disk) loses little: replay
and plot read up to the cut, with a warning.
"""
