"""The recorder: Zenoh samples to crash-safe, split, indexed MCAP files."""
