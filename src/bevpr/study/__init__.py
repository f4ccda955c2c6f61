"""``python -m bevpr.study NAME``: the paper's studies, one command each (``conf/study/NAME.yaml``).

:mod:`~bevpr.study.spec` reads a study and expands it into runs, :mod:`~bevpr.study.runner` runs them
(skipping finished runs, resuming interrupted ones), :mod:`~bevpr.study.analysis` computes the paired
tests and :mod:`~bevpr.study.report` writes ``experiments/results/NAME.{md,json,png}``.
"""
