"""Comparison of a reconstruction against ground truth: alignment, errors in mm, a report.

`tracks` reads the streams of a recording, `align` pairs them in time (by stamp, or by an
offset estimated from motion for a video without stamps), `metrics` computes the errors,
`control` builds a deliberately wrong reconstruction to show what bad looks like, `report`
writes CSV, PNG and HTML, `rerun_log` logs the errors next to the view.
"""
