"""Stage 3: the receding-horizon closed loop of paper equation (EMPCu), its audit and summary.

:mod:`~ccmpc.simulation.loop` runs a policy against a plant with targets revealed in time,
:mod:`~ccmpc.simulation.audit` checks the contraction inequality with an independent distance,
:mod:`~ccmpc.simulation.case` builds one run from its config (imported on its own: it
builds the controllers), and
:mod:`~ccmpc.simulation.columns` names the trajectory's columns and step statuses.
"""

from ccmpc.simulation.audit import audit, summarise
from ccmpc.simulation.columns import (
    COLUMNS,
    FAILED_STATUSES,
    NO_NLP,
    SUCCESS,
    trajectory_columns,
)
from ccmpc.simulation.loop import (
    Action,
    ContractionPolicy,
    Disturbance,
    MeasurementNoise,
    MPCPolicy,
    Policy,
    Scenario,
    SimResult,
    disturbance_text,
    simulate,
)

__all__ = [
    "COLUMNS", "FAILED_STATUSES", "NO_NLP", "SUCCESS", "Action", "ContractionPolicy",
    "Disturbance", "MPCPolicy", "MeasurementNoise", "Policy", "Scenario", "SimResult", "audit",
    "disturbance_text", "simulate", "summarise", "trajectory_columns",
]
