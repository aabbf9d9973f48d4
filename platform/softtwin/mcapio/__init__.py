"""The MCAP layer: strict records, tolerant scanning, summaries, sessions, inspection and recovery.

Below record/ and replay/; it knows MCAP and the softtwin metadata names, nothing about stages.
"""
