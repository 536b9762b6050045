"""Studies: the experiments run on the library, and what they write.

The paper's comparison variants and scenario report, the estimator comparisons and Monte Carlo
over power-ups, the accuracy draws of the generated C, the benchmarks, and the report with its
plots and ``docs/results.md``. The CLI calls these; the library never imports them.
"""
