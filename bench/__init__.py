"""Benchmarks: each bench/bench_<name>.py has a main() -> int; `python -m bench` runs them."""
