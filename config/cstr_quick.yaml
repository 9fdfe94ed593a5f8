# A small variant of config/cstr.yaml for the end-to-end test (about a minute): a shorter
# scenario and horizon, coarse verification, one sweep point. Writes under studies/cstr_quick/.
workdir: studies/cstr_quick
plant:
  model: cstr
  params: {arrhenius_degree: 5}   # every other parameter: the Henson & Seborg defaults
  discretisation: euler
  dt: 0.025
bounds: {x: [[0.0, 1.0], [300.0, 400.0]], u: [[280.0, 320.0]]}
region: {x: [[0.2, 0.8], [330.0, 370.0]]}
scenario:
  x0: [0.78, 333.0]
  t_end: 2.0
  targets: [{t: 0.0, x: [0.75, null]}, {t: 1.0, x: [0.5, null]}]
mpc:
  cost: input_energy
  u_ref: [300.0]
  u_scale: [10.0]
  beta: 0.05
  segments: [{tau: 0.025, N: 2, beta: 0.05}, {tau: 0.25, N: 2, beta: 0.3}]   # k_hat = 22
synthesis: {W_degree: 2, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: []}
verification: {grid: 20, random: 200, pairs: 60, u_grid: 101}
model_error: {cells: 12, recheck_samples: 60}
# the exact plant with the model-error margin (mpc.margin)
robustness:
  runs: [main]
  cases:
    exact_margin: {plant: exact, margin: {enabled: true}}
scaling: {k_hat: [12], N_last: [2], timescales: []}   # N_last = 2 is the main run
sweep: {beta: [0.05], N2: [2], tau2: [0.25]}
