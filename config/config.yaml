# The paper's coupled-tank example (McCloy, Wei & Bao), validated by workflow/schemas/config.schema.yaml.
plant:
  model: coupled_tanks
  params: {alpha1: 155.0, alpha2: 15.5, sigma1: 0.178, sigma2: 0.178, kp: 13.2, g: 980.0}
  discretisation: euler        # euler, as in the paper | exact (integrate the ODE over tau)
  dt: 1.0                      # tau_Delta, sampling period [s]
bounds: {x: [[0.0, 10.0], [0.0, 10.0]], u: [[0.0, 10.0]]}
# Contraction region for synthesis and verification. It excludes empty tanks: the Jacobian of
# sqrt(x) is unbounded at x = 0, so no uniformly bounded metric can certify a region touching 0.
region: {x: [[0.5, 10.0], [0.5, 10.0]]}
scenario:
  x0: [1.0, 1.0]
  t_end: 120.0
  targets: [{t: 0.0, x: [2.5, 2.5]}, {t: 40.0, x: [5.0, 5.0]}, {t: 80.0, x: [7.5, 7.5]}]
# Named scenarios beside the paper's: each base run listed in `runs` is repeated on it as the run
# scenario-<id>/<base run> (results/sims/scenario-falling/main/, ...; table scenarios.csv).
# falling: the paper's targets in reverse, from the equilibrium its run ends at (u* = 1.63 V
# holds 7.5 cm, 5.0 cm needs 1.33 V, 2.5 cm 0.94 V: equilibria in the region, u* in U, as in
# the rising scenario). Rising levels are driven by the pump (u up to 10 V, six to ten times u*);
# falling levels only by gravity: the fastest descent is u = 0, the lower bound of U, with the
# tanks draining at about 0.13 cm/s. So each contraction constraint
# d(x+, x*) <= sqrt(1 - beta) d(x, x*) must hold with the pump off or nearly off, met by the
# uncontrolled drift alone, or be relaxed where the drift is too slow: the constraint tested on
# the input's lower bound, where the MPC has no authority left. The first 40 s hold the start
# (x0 = x*, d = 0).
scenarios:
  falling:
    x0: [7.5, 7.5]
    t_end: 120.0
    targets: [{t: 0.0, x: [7.5, 7.5]}, {t: 40.0, x: [5.0, 5.0]}, {t: 80.0, x: [2.5, 2.5]}]
    runs: [main, baseline-single_timescale]
  # priced: the paper's targets under a known electricity price p(t) (1, and 5 in three peaks);
  # the MPCs minimise the priced pump energy sum_j pbar_j (tau_j / tau_Delta) ||u_j||^2
  # (ccmpc.economics). Each peak starts 10 s after a target takes effect and lasts 20 s: when
  # the target is revealed, the 31 s lookahead of MPC(1,10) and MPC(1) with N = 31 sees the
  # whole peak coming; the 4 s lookahead of MPC(1) with N = 4 (the same 4 decisions as
  # MPC(1,10): equal solve effort) sees it only 6 s later, 4 s before it starts, with about half
  # of the transient (sqrt(0.7)^6 = 0.34 of the distance) still to go. The sweep is repeated on
  # it (scenario-priced/sweep/<point>).
  priced:
    x0: [1.0, 1.0]
    t_end: 120.0
    targets: [{t: 0.0, x: [2.5, 2.5]}, {t: 40.0, x: [5.0, 5.0]}, {t: 80.0, x: [7.5, 7.5]}]
    price: [{t: 0.0, p: 1.0}, {t: 10.0, p: 5.0}, {t: 30.0, p: 1.0}, {t: 50.0, p: 5.0},
            {t: 70.0, p: 1.0}, {t: 90.0, p: 5.0}, {t: 110.0, p: 1.0}]
    runs: [main, baseline-short_horizon, baseline-single_timescale,
           baseline-contraction_controller, sweep]
# Model mismatch, an unmeasured disturbance and measurement noise (table robustness.csv): the
# MPC predicts with the Euler models and the nominal parameters; the plant is integrated
# exactly (RK4, 20 steps per s). leak: from t = 60 s an unmeasured outflow drains the lower
# tank at 0.05 cm/s (0.78 cm^3/s, about 4 % of its throughput at 5 cm); the contraction MPC
# has no disturbance model or integral action, so expect an offset. valve: the lower tank's
# orifice sigma2 opens 20 % (0.178 -> 0.2136) at t = 60 s; in the paper's model sigma2 sets the
# flow between the tanks, so the equilibria stay x1 = x2 and only the dynamics change. noise:
# Gaussian noise of 0.05 cm on both levels (1 % of the 5 cm target), two seeds.
robustness:
  runs: [main, baseline-short_horizon, baseline-contraction_controller]
  cases:
    exact: {plant: exact}
    leak: {plant: exact, disturbance: {t: 60.0, rate: [0.0, -0.05]}}
    valve: {plant: exact, disturbance: {t: 60.0, params: {sigma2: 0.2136}}}
    noise: {plant: exact, noise_std: 0.05, seed: 1}
    noise_seed2: {plant: exact, noise_std: 0.05, seed: 2}
    # The model-error margin (mpc.margin): the first step's constraint tightened by the metric's
    # certified one-step bound d(x+_plant, x+_model) <= Gamma_x d + Gamma_u |u - u*|, so that the
    # plant itself contracts at sqrt(1 - beta). The beta = 0.3 metric leaves no room near the
    # targets (its best one-step rate there is about 0.805, the margin asks 0.80), so the first
    # segment's metric is certified for beta = 0.35 (metric_beta) while the constraint still
    # demands sqrt(1 - 0.3) of the plant. With a declared disturbance the guarantee is a ball:
    # the constraint demands sqrt(1 - constraint_beta) < sqrt(1 - beta) and outside
    # r = dbar / (sqrt(1 - beta) - sqrt(1 - constraint_beta)) the plant contracts at
    # sqrt(1 - beta). The valve's bound is the largest change of the vector field it causes
    # over the region (0.25 cm/s in x2, checked by the config validation).
    exact_margin: {plant: exact, margin: {enabled: true, metric_beta: 0.35}}
    leak_margin:
      plant: exact
      disturbance: {t: 60.0, rate: [0.0, -0.05]}
      margin: {enabled: true, metric_beta: 0.5, constraint_beta: 0.4, disturbance_bound: [0.0, 0.05]}
    valve_margin:
      plant: exact
      disturbance: {t: 60.0, params: {sigma2: 0.2136}}
      margin: {enabled: true, metric_beta: 0.5, constraint_beta: 0.4, disturbance_bound: [0.0, 0.25]}
mpc:
  cost: input_energy           # l = ||u||^2, the paper's economic cost
  beta: 0.3
  segments: [{tau: 1.0, N: 1}, {tau: 10.0, N: 3}]
  discretisation: euler        # prediction model
synthesis:
  W_degree: 2                  # W = W(x2): u does not move x2 in one step, so W(x+) is u-free
  L_degree: 4
  objective: condition_number  # condition_number | L_norm
  margin: 1.0e-3               # Omega >= r I
  fallback_degrees: [[4, 6]]   # tried when W(x2) of degree 2 is infeasible (tau = 20, beta = 0.5 at tau = 10)
sweep: {beta: [0.1, 0.3, 0.5], N2: [1, 3, 5], tau2: [5.0, 10.0, 20.0]}
# Solve time against the horizon: MPC(1) with N = k_hat; MPC(1,10) with N_2 = N_last, i.e.
# k_hat = 1 + 10 N_2 = 11..101; and p = 1, 2, 3 timescales at k_hat = 31. Runs that are the same
# closed loop as the main run, a baseline or a sweep run are not repeated.
scaling:
  k_hat: [6, 11, 21, 31, 51, 101]
  N_last: [1, 2, 3, 5, 10]
  timescales:
    - [{tau: 1.0, N: 31}]                                   # p = 1: MPC(1), the baseline
    - [{tau: 1.0, N: 1}, {tau: 10.0, N: 3}]                 # p = 2: the main MPC(1,10)
    - [{tau: 1.0, N: 1}, {tau: 5.0, N: 2}, {tau: 10.0, N: 2}]   # p = 3: MPC(1,5,10)
