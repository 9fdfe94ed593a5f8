"""Presentation of a study: units and wording (:mod:`~ccmpc.report.units`), the output registry
(:mod:`~ccmpc.report.specs`), summary accessors (:mod:`~ccmpc.report.summaries`), table builders
(:mod:`~ccmpc.report.tables`), HTML (:mod:`~ccmpc.report.html`), figures and Rerun recordings."""
