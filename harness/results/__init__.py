"""Results of a run: reading the CSV (:func:`read_csv`), plots (:mod:`.plots`), the validation
report (:mod:`.report`) and animations (:mod:`.animate`)."""
from harness.results.read import read_csv

__all__ = ["read_csv"]
