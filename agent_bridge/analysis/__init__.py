"""The analysis workers: a process pool running the predictor, never on the event loop."""
