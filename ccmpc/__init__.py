"""ccmpc: contraction-constrained model predictive control of multi-timescale nonlinear processes.

The library behind the study of McCloy, Wei & Bao, "A Contraction-constrained Model Predictive
Control for Multi-timescale Nonlinear Processes", in layers that import only downwards:
:mod:`ccmpc.report` > :mod:`ccmpc.study` > :mod:`ccmpc.simulation` > :mod:`ccmpc.verify` >
:mod:`ccmpc.control` > :mod:`ccmpc.geodesic` > :mod:`ccmpc.synthesis` > :mod:`ccmpc.processes` >
the utilities :mod:`ccmpc.polynomial`, :mod:`ccmpc.interval`, :mod:`ccmpc.codegen`, :mod:`ccmpc.io`,
:mod:`ccmpc.status` (the statuses of a controller step and of each stage's artifact) and
:mod:`ccmpc.jobserver` (the workflow's jobs forked from one process that imported them). The
Snakemake workflow in ``workflow/`` wires the stages; nothing here reads a global config.
"""

__version__ = "0.1.0"
