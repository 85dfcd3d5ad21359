"""The benchmarks: `escooter-sil bench` runs them all; each is also `python -m hil.bench.NAME`."""
