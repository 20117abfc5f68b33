"""Aggregation of a Table 2 sweep (``python -m dqn_patrol.table2``), one concept per module.

``sweep`` reads a sweep dir into :class:`~dqn_patrol.analysis.jobs.Job` rows (``jobs``); ``stats`` holds the
bootstrap; ``table`` and ``claims`` turn the rows into Table 2's cells and verdicts on section 4.3's claims, beside
the paper's figures (``paper``); ``report``, ``figures`` and ``route`` write them; ``aggregate`` runs it all.
"""
