"""The user commands of the command line: calibrate, predict, identifiability."""
