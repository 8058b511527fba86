"""Reproducing the paper's experiments: analysis of runs, figures, tables and sweeps."""
