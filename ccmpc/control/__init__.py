"""Controllers of the study: the contraction-constrained MPC (EMPC), the unconstrained economic
MPC, the contraction controller (ctl int taus), and what they share.

:mod:`~ccmpc.control.settings` (every option and its default), :mod:`~ccmpc.control.status`
(IPOPT's return status as a step status of :mod:`ccmpc.status`), :mod:`~ccmpc.control.result`
(segments and solve results),
:mod:`~ccmpc.control.economics` (the cost and the price), :mod:`~ccmpc.control.mpc` (the
implicit MPC), :mod:`~ccmpc.control.economic` (the economic MPC),
:mod:`~ccmpc.control.contraction` (the contraction controller), :mod:`~ccmpc.control.kkt`
(the verified active-set Newton step) and :mod:`~ccmpc.control.plan_check` (the independent
check of a plan's contraction constraints).
"""
