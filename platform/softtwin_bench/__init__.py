"""Benchmarks: figures measured in one run, ratios against the bare libraries."""
