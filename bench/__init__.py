"""Benchmarks (not tests): ``python -m bench core`` — see README.md, "Performance"."""
