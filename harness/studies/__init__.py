"""Studies made of many runs: the thesis validation (:mod:`.validation`), regression checks
(:mod:`.regress`), calibration scans (:mod:`.calibrate`), parameter sweeps on Dask (:mod:`.sweep`)
and co-simulation benchmarks (:mod:`.bench`)."""
