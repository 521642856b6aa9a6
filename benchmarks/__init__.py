"""motojax benchmarks: each module runs as ``python -m benchmarks.<name> [--quick] [--out DIR]``
and writes ``<name>-<backend>.json`` and ``.md`` to ``benchmarks/results/`` (or ``--out``,
or the ``MOTOJAX_BENCH_OUT`` environment variable). ``python -m benchmarks.run`` runs them all."""
