"""Evaluations of the estimators that users run: Monte Carlo consistency (NEES, NIS;
:mod:`.consistency`), a campaign of seeded runs testing the paper's claims (:mod:`.campaign`,
statistics :mod:`.stats`), the linear accuracy reference (:mod:`.bound`), and the timings
(:mod:`.bench`, :mod:`.smoother_cost`). Each builds on :mod:`qukf.runs`.
"""
