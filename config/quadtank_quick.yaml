# A small variant of config/quadtank.yaml for the end-to-end test: the minimum-phase quadruple
# tank (Johansson's P-), two targets, a short horizon, coarse checks. Writes under
# studies/quadtank_quick/.
workdir: studies/quadtank_quick
plant:
  model: quadtank
  params: {}                    # Johansson's P- (the process's defaults)
  discretisation: euler
  dt: 5.0
bounds: {x: [[0.5, 30.0], [0.5, 30.0], [0.5, 30.0], [0.5, 30.0]], u: [[0.0, 10.0], [0.0, 10.0]]}
region: {x: [[5.0, 20.0], [5.0, 20.0], [0.5, 12.0], [0.5, 12.0]]}
scenario:
  x0: [8.0, 8.0, 0.98, 0.97]
  t_end: 300.0
  targets: [{t: 0.0, x: [12.0, 12.0, null, null]}, {t: 150.0, x: [10.0, 14.0, null, null]}]
mpc:
  cost: input_energy
  beta: 0.1
  segments: [{tau: 5.0, N: 1, beta: 0.1}, {tau: 20.0, N: 2, beta: 0.1}]   # k_hat = 9
synthesis: {W_degree: 0, L_degree: 2, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: [], check_grid: 11, bounds_grid: 11}
verification: {grid: 6, random: 200, pairs: 40, u_grid: 11}
model_error: {cells: 3, recheck_samples: 40}   # 3^4 cells: the tau = 20 bound in ~15 s
# the exact plant with the model-error margin (mpc.margin)
robustness:
  runs: [main]
  cases:
    exact_margin: {plant: exact, margin: {enabled: true}}
scaling: {k_hat: [9], N_last: [2], timescales: []}   # the main run and the MPC(5) baseline
sweep: {beta: [0.1], N2: [2], tau2: [20.0]}   # the main run
