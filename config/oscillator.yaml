# A lightly damped oscillator with a hardening spring (config/processes/oscillator.py), from its
# equations through the same pipeline:
#   snakemake --cores 2 --configfile config/oscillator.yaml
# A whole study (it names plant.model) with the user's own process module (plant.module); it
# writes under studies/oscillator/. Units: m, m/s, N, s. The SOS route, the range of x+ and the
# equilibria are derived from rhs_drift and B_c (ccmpc.processes.derive, equilibria).
workdir: studies/oscillator
plant:
  model: oscillator
  module: processes/oscillator.py     # relative to this file
  # M = 1 kg, k = 4 N/m, k3 = 2 N/m^3, c = 0.4 N s/m: omega_0 = 2 rad/s (period 3.1 s),
  # damping ratio 0.1 (the free oscillation decays by 1/e in 2.5 s)
  params: {M: 1.0, k: 4.0, k3: 2.0, c: 0.4}
  discretisation: euler
  dt: 0.05                     # tau_Delta = 50 ms, 63 steps per period
bounds: {x: [[-2.0, 2.0], [-3.0, 3.0]], u: [[-10.0, 10.0]]}   # force within 10 N
region: {x: [[-1.0, 1.0], [-1.5, 1.5]]}
scenario:
  x0: [0.0, 0.0]
  t_end: 15.0
  # Targets at rest: the position is given, the velocity (null) is completed to 0 and the
  # force to F* = k x + k3 x^3. Five seconds each (the open loop would ring for ~10 s).
  targets: [{t: 0.0, x: [0.6, null]}, {t: 5.0, x: [-0.6, null]}, {t: 10.0, x: [0.3, null]}]
# the priced scenario: the force's energy at a known price (1, and 5 for one second starting
# half a second after each target change). MPC(0.05,0.25)'s 1.7 s lookahead and MPC(0.05) with
# N = 34 see the peak coming when the target is revealed; MPC(0.05) with N = 10 (the same 10
# decisions: equal effort, 0.5 s lookahead) sees it at once too but not its end. The sweep is
# repeated on it.
scenarios:
  priced:
    x0: [0.0, 0.0]
    t_end: 15.0
    targets: [{t: 0.0, x: [0.6, null]}, {t: 5.0, x: [-0.6, null]}, {t: 10.0, x: [0.3, null]}]
    price: [{t: 0.0, p: 1.0}, {t: 0.5, p: 5.0}, {t: 1.5, p: 1.0}, {t: 5.5, p: 5.0},
            {t: 6.5, p: 1.0}, {t: 10.5, p: 5.0}, {t: 11.5, p: 1.0}]
    runs: [main, baseline-short_horizon, baseline-single_timescale,
           baseline-contraction_controller, sweep]
# Model mismatch (the exact plant, RK4 against the Euler models the MPC predicts with), a
# constant push of 0.5 N towards -x from t = 7.5 s (unmeasured), a
# spring 50 % harder from t = 7.5 s (k3 = 3 N/m^3) and measurement noise (5 mm, 2 cm/s).
robustness:
  runs: [main, baseline-short_horizon, baseline-contraction_controller]
  cases:
    exact: {plant: exact}
    push: {plant: exact, disturbance: {t: 7.5, rate: [0.0, -0.5]}}
    harder_spring: {plant: exact, disturbance: {t: 7.5, params: {k3: 3.0}}}
    noise: {plant: exact, noise_std: [0.005, 0.02], seed: 1}
    # the model-error margin (mpc.margin; see config/config.yaml): the first step's constraint
    # tightened by the metric's certified one-step bound of the Euler model's error
    exact_margin: {plant: exact, margin: {enabled: true}}
mpc:
  cost: input_energy           # l = (F / 5 N)^2: the force's energy
  u_scale: [5.0]
  beta: 0.1
  segments: [{tau: 0.05, N: 4}, {tau: 0.25, N: 6}]   # k_hat = 4 + 6 * 5 = 34 steps, 1.7 s
  discretisation: euler
synthesis: {W_degree: 2, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: [[4, 6]]}
verification: {grid: 60, random: 2000, pairs: 500, u_grid: 401}
# Solve time against the horizon: MPC(0.05) with N = k_hat; MPC(0.05,0.25) with N_2 = N_last,
# k_hat = 4 + 5 N_2 = 9..54; p = 1, 2, 3 timescales at k_hat = 34. Runs equal to the main run or
# a baseline are reused.
scaling:
  k_hat: [6, 11, 21, 34, 51, 101]
  N_last: [1, 2, 4, 6, 10]
  timescales:
    - [{tau: 0.05, N: 34}]                                       # p = 1: baseline
    - [{tau: 0.05, N: 4}, {tau: 0.25, N: 6}]                     # p = 2: main
    - [{tau: 0.05, N: 4}, {tau: 0.1, N: 5}, {tau: 0.25, N: 4}]   # p = 3
# beta per step of every segment; tau_1 = 0.05 s at beta = 0.2 asks more force than 10 N has
# in a fifth of the verified pairs (the verification says so): the sweep shows that limit.
sweep: {beta: [0.05, 0.1, 0.2], N2: [2, 4, 6], tau2: [0.1, 0.25, 0.5]}
