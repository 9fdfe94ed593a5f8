"""Stage 1: discrete-time control contraction metrics by sum-of-squares programming, (min:sos).

:mod:`~ccmpc.synthesis.sos` is the SOS layer, :mod:`~ccmpc.synthesis.dccm` synthesises one metric
per ``(tau, beta)``, :mod:`~ccmpc.synthesis.metric` is the artifact and its evaluator (no cvxpy).
"""
