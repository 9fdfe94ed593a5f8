# The quadruple-tank process of Johansson (IEEE TCST 8(3), 2000), minimum phase (setting P-:
# gamma1, gamma2 = 0.70, 0.60), through the same pipeline:
#   snakemake --cores 2 --configfile config/quadtank.yaml      (or: make study-quadtank)
# A whole study (it names plant.model): it stands alone and writes under studies/quadtank/.
# config/quadtank_nmp.yaml is the same study in the non-minimum-phase setting P+.
# Units: levels cm, pump voltages V, time s.
workdir: studies/quadtank
plant:
  model: quadtank
  params: {gamma1: 0.70, gamma2: 0.60, k1: 3.33, k2: 3.35}   # P-; areas, outlets, g: defaults
  discretisation: euler
  dt: 5.0                      # tau_Delta = tau_1 = 5 s
bounds: {x: [[0.5, 30.0], [0.5, 30.0], [0.5, 30.0], [0.5, 30.0]], u: [[0.0, 10.0], [0.0, 10.0]]}
# Contraction region: lower levels 5-20 cm, upper levels 0.5-12 cm (empty tanks excluded: the
# outflow's sqrt(h) has an unbounded derivative at 0). It contains every target below.
region: {x: [[5.0, 20.0], [5.0, 20.0], [0.5, 12.0], [0.5, 12.0]]}
# Targets give h1, h2; the process completes h3, h4 on the equilibrium manifold (null). From the
# equilibrium at (8, 8) cm: four changes of the lower levels, 10 min each.
scenario:
  x0: [8.0, 8.0, 0.976, 0.965]
  t_end: 2400.0
  targets: [{t: 0.0, x: [12.0, 12.0, null, null]}, {t: 600.0, x: [10.0, 14.0, null, null]},
            {t: 1200.0, x: [14.0, 10.0, null, null]}, {t: 1800.0, x: [9.0, 9.0, null, null]}]
# priced: the pump energy at a known price (1, and 5 in peaks starting 30 s after each target
# change and lasting 120 s): MPC(5,20)'s 90 s lookahead sees a peak when the target is revealed,
# the equal-effort MPC(5) with N = 6 (30 s) only as it starts.
scenarios:
  priced:
    x0: [8.0, 8.0, 0.976, 0.965]
    t_end: 1800.0
    targets: [{t: 0.0, x: [12.0, 12.0, null, null]}, {t: 600.0, x: [10.0, 14.0, null, null]},
              {t: 1200.0, x: [14.0, 10.0, null, null]}]
    price: [{t: 0.0, p: 1.0}, {t: 30.0, p: 5.0}, {t: 150.0, p: 1.0}, {t: 630.0, p: 5.0},
            {t: 750.0, p: 1.0}, {t: 1230.0, p: 5.0}, {t: 1350.0, p: 1.0}]
    runs: [main, baseline-short_horizon, baseline-single_timescale,
           baseline-contraction_controller, sweep]
robustness:
  runs: [main, baseline-short_horizon, baseline-contraction_controller]
  cases:
    exact: {plant: exact}
    noise: {plant: exact, noise_std: 0.05, seed: 1}
    exact_margin: {plant: exact, margin: {enabled: true}}
mpc:
  cost: input_energy           # l = v1^2 + v2^2, the pump energy
  beta: 0.1
  # beta per segment as the physics allows: the two directions the pumps cannot move in one step
  # contract only at the outflow rates (0.009-0.08 1/s), so beta = 0.1 per 5 s (0.021 1/s) and
  # 0.3 per 20 s (0.018 1/s); at tau = 40 s no constant-W certificate exists for beta = 0.3.
  segments: [{tau: 5.0, N: 2, beta: 0.1}, {tau: 20.0, N: 4, beta: 0.3}]   # k_hat = 18, 90 s
  discretisation: euler
# Constant W (W_degree 0): every state is moved by a pump within one step or two, and a W that
# depends on a state the inputs move makes W(x+) depend on u. L is quadratic in z = sqrt(h).
synthesis: {W_degree: 0, L_degree: 2, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: [], check_grid: 11, bounds_grid: 11}
verification: {grid: 8, random: 2000, pairs: 300, u_grid: 441}
model_error: {cells: 4, recheck_samples: 200}
sweep: {beta: [0.1], N2: [1, 2, 4, 8], tau2: [10.0, 20.0]}
scaling:
  k_hat: [6, 10, 18, 34]
  N_last: [1, 2, 4, 8]
  timescales:
    - [{tau: 5.0, N: 18, beta: 0.1}]                                           # p = 1
    - [{tau: 5.0, N: 2, beta: 0.1}, {tau: 20.0, N: 4, beta: 0.3}]              # p = 2: main
    - [{tau: 5.0, N: 2, beta: 0.1}, {tau: 10.0, N: 2, beta: 0.2}, {tau: 20.0, N: 3, beta: 0.3}]
