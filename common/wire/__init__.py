"""What travels between the processes: the messages, their msgpack codec, the keys and the CAN frames."""
