# The heated body (config/processes/heated_body.py), small enough to run in seconds:
#   snakemake --cores 2 --configfile config/heated_body_quick.yaml
# docs/own_process.md walks through it; config/heated_body.yaml is the whole study.
# Units: temperature K, heating power W, time s. Writes under studies/heated_body_quick/.
workdir: studies/heated_body_quick
plant:
  model: heated_body
  module: processes/heated_body.py    # relative to this file
  params: {}                          # C = 20 J/K, A = 0.01 m^2, eps = 0.9, h = 10, T_a = 300 K
  discretisation: euler
  dt: 1.0
bounds: {x: [[300.0, 800.0]], u: [[0.0, 200.0]]}   # the heater gives 0-200 W
region: {x: [[400.0, 650.0]]}                        # where the metric is certified
scenario:
  x0: [480.0]
  t_end: 200.0
  targets: [{t: 0.0, x: [500.0]}, {t: 100.0, x: [470.0]}]
mpc:
  cost: input_energy                  # l = (P / 100 W)^2
  u_scale: [100.0]
  beta: 0.04
  # beta per segment: cooling is only the body's own loss, so 4 % per second (0.3 per 10 s)
  segments: [{tau: 1.0, N: 3, beta: 0.04}, {tau: 10.0, N: 2, beta: 0.3}]
synthesis: {W_degree: 0, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: []}
verification: {grid: 20, random: 50, pairs: 20, u_grid: 41}
model_error: {cells: 4, recheck_samples: 20}
baselines: []
scaling: {k_hat: [], N_last: []}
sweep: {beta: [0.04], N2: [2], tau2: [10.0]}
