# A body heated electrically and cooled by radiation (T^4) and convection, one state (n = 1):
#   snakemake --cores 2 --configfile config/heated_body.yaml
# A whole study (it names plant.model): it stands alone and writes under studies/heated_body/.
# The process is the user's module config/processes/heated_body.py (plant.module), written from
# its equations only (rhs_drift and B_c); docs/own_process.md walks through it.
# Units: temperature K, heating power W, time s.
workdir: studies/heated_body
plant:
  model: heated_body
  module: processes/heated_body.py    # relative to this file
  params: {C: 20.0, A: 0.01, eps: 0.9, h: 10.0, T_a: 300.0}   # J/K, m^2, 1, W/(m^2 K), K
  discretisation: euler
  dt: 1.0                      # tau_Delta = 1 s; the thermal time constant is 30-90 s
bounds: {x: [[300.0, 800.0]], u: [[0.0, 200.0]]}   # the heater gives 0-200 W
# Contraction region: 400-650 K. Every temperature is an equilibrium (P* = the loss, 20-122 W).
region: {x: [[400.0, 650.0]]}
# A heat treatment: heat to 550 K, soak higher at 600 K, cool to 480 K, reheat to 520 K; 200 s
# per target. Heating is driven by up to 200 W (9 K/s at 400 K); cooling only by the body's own
# loss (the heater off), 1.6 K/s at 450 K and 6 K/s at 650 K.
scenario:
  x0: [420.0]
  t_end: 800.0
  targets: [{t: 0.0, x: [550.0]}, {t: 200.0, x: [600.0]}, {t: 400.0, x: [480.0]},
            {t: 600.0, x: [520.0]}]
# priced: the heater's energy at a known price (1, and 5 in peaks starting 20 s after each
# target change and lasting 40 s): MPC(1,10)'s 55 s lookahead sees a peak when the target is
# revealed, the equal-effort MPC(1) with N = 10 only 10 s later.
scenarios:
  priced:
    x0: [420.0]
    t_end: 600.0
    targets: [{t: 0.0, x: [550.0]}, {t: 200.0, x: [600.0]}, {t: 400.0, x: [520.0]}]
    price: [{t: 0.0, p: 1.0}, {t: 20.0, p: 5.0}, {t: 60.0, p: 1.0}, {t: 220.0, p: 5.0},
            {t: 260.0, p: 1.0}, {t: 420.0, p: 5.0}, {t: 460.0, p: 1.0}]
    runs: [main, baseline-short_horizon, baseline-single_timescale,
           baseline-contraction_controller, sweep]
# Model mismatch (the exact plant: RK4, one substep per second), warmer surroundings from
# t = 300 s (T_a 300 -> 330 K, unmeasured: less loss, the MPC's model overestimates cooling) and
# measurement noise of 0.5 K, each against the Euler models the MPC predicts with.
robustness:
  runs: [main, baseline-short_horizon, baseline-contraction_controller]
  cases:
    exact: {plant: exact}
    warm_room: {plant: exact, disturbance: {t: 300.0, params: {T_a: 330.0}}}
    noise: {plant: exact, noise_std: 0.5, seed: 1}
    exact_margin: {plant: exact, margin: {enabled: true}}
mpc:
  cost: input_energy           # l = (P / 100 W)^2: the heater's energy
  u_scale: [100.0]
  beta: 0.04
  # beta per segment as the physics allows: cooling is the body's own loss, at least 2.2 % of
  # the distance to the coolest target per second over the region, so beta = 0.04 per 1 s
  # (sqrt(0.96) = 0.980 per step) and 0.3 per 10 s (0.837); k_hat = 5 + 5 * 10 = 55 s.
  segments: [{tau: 1.0, N: 5, beta: 0.04}, {tau: 10.0, N: 5, beta: 0.3}]
  discretisation: euler
# Constant W (W_degree 0): the heater moves the only state. L of degree 4 can cancel the
# Euler Jacobian's dependence on T (cubic): with a constant W the default Newton-polytope Gram
# basis certifies only such an L (L_degree 2 is infeasible at every tau, beta).
synthesis: {W_degree: 0, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: []}
verification: {grid: 200, random: 2000, pairs: 500, u_grid: 401}
model_error: {cells: 25, recheck_samples: 200}
baselines: [single_timescale, short_horizon, unconstrained, contraction_controller]
sweep: {beta: [0.02, 0.04], N2: [2, 5], tau2: [5.0, 10.0, 20.0]}
# Solve time against the horizon: MPC(1) with N = k_hat; MPC(1,10) with N_2 = N_last, i.e.
# k_hat = 5 + 10 N_2 = 15..105; p = 1, 2, 3 timescales at k_hat = 55. Runs that are the same
# closed loop as the main run, a baseline or a sweep run are not repeated.
scaling:
  k_hat: [15, 25, 55, 105]
  N_last: [1, 2, 5, 10]
  timescales:
    - [{tau: 1.0, N: 55, beta: 0.04}]                                             # p = 1
    - [{tau: 1.0, N: 5, beta: 0.04}, {tau: 10.0, N: 5, beta: 0.3}]                # p = 2: main
    - [{tau: 1.0, N: 5, beta: 0.04}, {tau: 5.0, N: 2, beta: 0.15}, {tau: 10.0, N: 4, beta: 0.3}]
