"""Recordings into Rerun: `softtwin view` (convert a recording to an .rrd with a blueprint, or spawn a viewer)."""
