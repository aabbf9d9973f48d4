"""The reconstruction pipeline: sources, stage cores and the runners that wire them on the bus."""
