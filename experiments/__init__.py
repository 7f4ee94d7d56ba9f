"""Experiment configs, the runner, metrics, tables, plots and the command line."""
