"""Comparison harness: metrics (CEP95 absolute/relative), runner, reports."""
