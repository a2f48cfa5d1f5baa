"""The benchmark harness of lattice-solid (``lsm bench``), importable as ``lattice_solid.benchmarks``.

    lsm bench [SUITE ...] --out DIR [--quick]

Suites (one module each): ``throughput`` (suite_throughput), ``parallel`` (suite_parallel),
``work-precision`` (suite_work_precision), ``stability`` (suite_stability), ``skip``
(suite_skip).  ``harness`` holds what they share: machine facts, medians of repeats with their
spread, A/B measurements alternating in the same run, the JSON file, the plots and the table.
``throughput`` and ``native_throughput`` are the earlier stand-alone scripts the suites import.
See benchmarks/README.md for what each figure shows.  No test asserts a time.
"""

SUITES = ("throughput", "parallel", "work-precision", "stability", "skip")
