"""The paper's reproduction, apart from the engine: claims, experiments, verdicts, figures, report.

``csfilter reproduce`` (:mod:`csfilter.paper.reproduce`) runs the experiments
(:mod:`~csfilter.paper.experiments`), judges the claims fixed in advance
(:mod:`~csfilter.paper.claims`) with :mod:`~csfilter.paper.verdicts`, and writes the figures
(:mod:`~csfilter.paper.figures`) and the report (:mod:`~csfilter.paper.report`). The engine
(``csfilter``'s other modules) never imports this package.
"""
