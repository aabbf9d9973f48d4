"""The replayer: recordings back onto the bus, bit-faithful and timed."""
