# A small variant of config/oscillator.yaml for the end-to-end test: a short scenario, coarse
# verification, the main run only. Writes under studies/oscillator_quick/.
workdir: studies/oscillator_quick
plant:
  model: oscillator
  module: processes/oscillator.py     # relative to this file
  params: {}                          # M = 1 kg, k = 4 N/m, k3 = 2 N/m^3, c = 0.4 N s/m
  discretisation: euler
  dt: 0.05
bounds: {x: [[-2.0, 2.0], [-3.0, 3.0]], u: [[-10.0, 10.0]]}
region: {x: [[-1.0, 1.0], [-1.5, 1.5]]}
scenario:
  x0: [0.0, 0.0]
  t_end: 6.0
  targets: [{t: 0.0, x: [0.5, null]}, {t: 3.0, x: [-0.5, null]}]   # at rest: v completed (0)
mpc:
  cost: input_energy
  u_scale: [5.0]
  beta: 0.2
  segments: [{tau: 0.05, N: 3}, {tau: 0.25, N: 2}]
synthesis: {W_degree: 2, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: []}
verification: {grid: 12, random: 50, pairs: 20, u_grid: 41}
model_error: {cells: 4, recheck_samples: 20}
baselines: []
scaling: {k_hat: [], N_last: []}
sweep: {beta: [0.2], N2: [2], tau2: [0.25]}
