"""Cleaning and analysis of pressure-station sessions: outlier filter, hysteresis loops, report."""
