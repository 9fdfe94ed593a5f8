"""ccmpc: contraction-constrained model predictive control of multi-timescale nonlinear processes.

A library with one module per idea of McCloy, Wei & Bao, "A Contraction-constrained Model
Predictive Control for Multi-timescale Nonlinear Processes": models, sum-of-squares metric
synthesis, geodesics, controllers, the multi-timescale MPC, simulation, verification, recording
and plots. The Snakemake workflow in ``workflow/`` wires these stages together.
"""

__version__ = "0.1.0"
