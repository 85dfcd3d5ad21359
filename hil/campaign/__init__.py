"""Fault campaigns: a matrix of lockstep runs over axes and seeds, on Dask, with the map.

``matrix`` reads the TOML and builds every run; ``engine`` is the Dask cluster (local or
remote); ``job`` is what a worker does for one run; ``driver`` keeps results.csv, skips what
finished and shows progress; ``results`` makes summary.csv and the table; ``heatmap`` map.png.
"""
