"""The paper's reproduction, apart from the engine: claims, experiments, verdicts, figures, report.

``csfilter reproduce`` (:mod:`csfilter.paper.command`, which calls
:func:`csfilter.paper.reproduce.reproduce`) runs the experiments
(:mod:`~csfilter.paper.experiments`), judges the claims fixed in advance
(:mod:`~csfilter.paper.claims`) with :mod:`~csfilter.paper.verdicts`, and writes the figures
(:mod:`~csfilter.paper.figures`) and the report (:mod:`~csfilter.paper.report`). The engine
imports nothing of it: the grid heatmap and the look the paper's figures share with the sweep
figures of ``csfilter sweep`` are the engine's (:mod:`csfilter.plotting`).
"""
