"""Evaluation: the test protocol, predictions of every method, per-pair metrics and the results
database."""
