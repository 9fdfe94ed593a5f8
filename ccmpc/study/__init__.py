"""A study: its config (:mod:`~ccmpc.study.config`) and the runs it consists of, with every
result path (:mod:`~ccmpc.study.runs`, the run registry)."""
