"""Studies made of many runs: the thesis validation (:mod:`.validation`), regression checks
(:mod:`.regress`; of a single FMU, :mod:`.regress_fmu`), calibration scans (:mod:`.calibrate`), parameter sweeps on Dask (:mod:`.sweep`)
and co-simulation benchmarks (:mod:`.bench`)."""
