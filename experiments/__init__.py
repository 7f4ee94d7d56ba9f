"""Experiment configs, the runner, metrics, tables, plots, the calibration report, the user
commands and the command line."""
