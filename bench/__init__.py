"""Benchmarks: each ``bench/bench_<area>.py`` measures one area and returns a Markdown section."""
