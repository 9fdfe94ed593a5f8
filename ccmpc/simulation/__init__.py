"""Stage 3: the receding-horizon closed loop of paper equation (EMPCu), its audit and summary.

:mod:`~ccmpc.simulation.loop` runs a policy against a plant with targets revealed in time,
:mod:`~ccmpc.simulation.audit` checks the contraction inequality with an independent distance,
:mod:`~ccmpc.simulation.case` builds one run from its config, and
:mod:`~ccmpc.simulation.columns` names the trajectory's columns and step statuses. The package
imports none of them: a reader of trajectories (the report) loads no controller.
"""
