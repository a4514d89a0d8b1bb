"""Reliability: fuzzed inputs (hypothesis) and faults (kills) against the input layer and the results store."""
