# A small variant of config/config.yaml for the end-to-end test: two sweep points (one without a
# degree-2 certificate), coarse verification, a shorter horizon and scenario, one short falling
# scenario for the main MPC.
# A whole study (it names plant.model): `snakemake --configfile config/quick.yaml` does not lay it
# over config/config.yaml; every section the study needs is set here, schema defaults fill the rest.
plant:
  model: coupled_tanks
  params: {alpha1: 155.0, alpha2: 15.5, sigma1: 0.178, sigma2: 0.178, kp: 13.2, g: 980.0}
  discretisation: euler
  dt: 1.0
bounds: {x: [[0.0, 10.0], [0.0, 10.0]], u: [[0.0, 10.0]]}
region: {x: [[0.5, 10.0], [0.5, 10.0]]}
scenario:
  x0: [1.0, 1.0]
  t_end: 40.0
  targets: [{t: 0.0, x: [2.5, 2.5]}, {t: 20.0, x: [5.0, 5.0]}]
# falling levels (see config/config.yaml): the pump off, the constraint met by drainage alone
scenarios:
  falling:
    x0: [5.0, 5.0]
    t_end: 40.0
    targets: [{t: 0.0, x: [3.75, 3.75]}, {t: 20.0, x: [2.5, 2.5]}]
    runs: [main]
  # a price peak 5 s after the target change (seen by MPC(1,10)'s 11 s lookahead at
  # once, by the equal-effort MPC(1) with N = 2 only 3 s later)
  priced:
    x0: [1.0, 1.0]
    t_end: 40.0
    targets: [{t: 0.0, x: [2.5, 2.5]}, {t: 20.0, x: [5.0, 5.0]}]
    price: [{t: 0.0, p: 1.0}, {t: 25.0, p: 5.0}, {t: 35.0, p: 1.0}]
    runs: [main, baseline-short_horizon]
# one case with all three perturbations: the exact plant, a leak and measurement noise
robustness:
  runs: [main]
  cases:
    all: {plant: exact, disturbance: {t: 25.0, rate: [0.0, -0.05]}, noise_std: 0.05, seed: 1}
    # the exact plant with and without the model-error margin (mpc.margin)
    exact: {plant: exact}
    exact_margin: {plant: exact, margin: {enabled: true, metric_beta: 0.35}}
mpc:
  cost: input_energy
  beta: 0.3
  segments: [{tau: 1.0, N: 1}, {tau: 10.0, N: 1}]   # k_hat = 11 keeps MPC(1) quick
synthesis: {W_degree: 2, L_degree: 4, objective: condition_number, margin: 1.0e-3, fallback_degrees: []}
verification: {grid: 20, random: 200, pairs: 100, u_grid: 101}
model_error: {recheck_samples: 100}
sweep: {beta: [0.3], N2: [1], tau2: [10.0, 20.0]}   # tau2 = 20 has no degree-2 certificate: tests the infeasible path
scaling: {k_hat: [6], N_last: [1], timescales: []}   # N_last = 1 is the main run
