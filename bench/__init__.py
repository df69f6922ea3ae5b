"""Benchmark harness: named cases (:mod:`bench.cases`), quality metrics (:mod:`bench.metrics`),
the runner (``python bench/run.py``) and the Markdown summary (``python bench/summarize.py``).

Import as ``bench.cases`` / ``bench.metrics`` with the repository root on ``sys.path``
(tests do ``sys.path.insert(0, <repo root>)``), or as ``plastic_deform.bench.*``.
Only numpy and scipy are needed; the solver is imported lazily by the runner.
"""
