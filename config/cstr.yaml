# The exothermic CSTR of Henson & Seborg through the same pipeline:
#   snakemake --cores 2 --configfile config/cstr.yaml
# A whole study (it names plant.model): it stands alone, not laid over config/config.yaml; it
# writes under studies/cstr/.
# Units: concentration mol/L, temperatures K, time min. Validated by the schema
# (ccmpc/study/config.schema.yaml) and by the process's own parameter schema
# (ccmpc/processes/cstr.py).
workdir: studies/cstr
plant:
  model: cstr
  params: {q: 100.0, V: 100.0, c_Af: 1.0, T_f: 350.0, rho: 1000.0, C_p: 0.239, dH: -5.0e+4,
           E_over_R: 8750.0, k0: 7.2e+10, UA: 5.0e+4,
           arrhenius_degree: 5}   # Chebyshev model of k(T) in the SOS programme (error recorded)
  discretisation: euler
  dt: 0.025                    # tau_Delta = 1.5 s: the heat-exchange time constant is 0.48 min
bounds: {x: [[0.0, 1.0], [300.0, 400.0]], u: [[280.0, 320.0]]}   # coolant 280-320 K
# Contraction region: the equilibrium curve from c_A = 0.21 (T = 370 K) to 0.79 (T = 332 K),
# which crosses the open-loop unstable operating points (c_A 0.27-0.72 at these parameters).
region: {x: [[0.2, 0.8], [330.0, 370.0]]}
scenario:
  x0: [0.78, 333.0]
  t_end: 12.0
  # Targets are equilibria: the process completes T from c_A (null). Low conversion on the
  # stable branch, then the open-loop unstable nominal point, then high conversion. Four
  # minutes each: the economic optimum contracts at the demanded rate sqrt(1 - 0.05) per 1.5 s,
  # and a 50-67 % change of c_A needs about 3.7-4.0 min of such steps to come within 1 %.
  targets: [{t: 0.0, x: [0.75, null]}, {t: 4.0, x: [0.5, null]}, {t: 8.0, x: [0.3, null]}]
# the priced scenario for the CSTR: the coolant's energy at a known price (1, and 5 in three peaks, each
# starting 0.5 min after a target change and lasting 1 min). When a target is revealed the
# 1.1 min lookahead of MPC(0.025,0.25) and MPC(0.025) with N = 44 sees the peak coming; the
# 0.2 min lookahead of MPC(0.025) with N = 8 (the same 8 decisions: equal effort) only 0.3 min
# later. The sweep is repeated on it.
scenarios:
  priced:
    x0: [0.78, 333.0]
    t_end: 6.0
    targets: [{t: 0.0, x: [0.75, null]}, {t: 2.0, x: [0.5, null]}, {t: 4.0, x: [0.3, null]}]
    price: [{t: 0.0, p: 1.0}, {t: 0.5, p: 5.0}, {t: 1.5, p: 1.0}, {t: 2.5, p: 5.0},
            {t: 3.5, p: 1.0}, {t: 4.5, p: 5.0}, {t: 5.5, p: 1.0}]
    runs: [main, baseline-short_horizon, baseline-single_timescale,
           baseline-contraction_controller, sweep]
# Model mismatch (the exact plant), a feed 5 K warmer from t = 6 min (unmeasured: more heat
# released, the unstable middle equilibrium harder to hold) and measurement noise (0.005 mol/L,
# 0.5 K), each against the Euler models the MPC predicts with.
robustness:
  runs: [main, baseline-short_horizon, baseline-contraction_controller]
  cases:
    exact: {plant: exact}
    warm_feed: {plant: exact, disturbance: {t: 6.0, params: {T_f: 355.0}}}
    noise: {plant: exact, noise_std: [0.005, 0.5], seed: 1}
    # the model-error margin (mpc.margin; see config/config.yaml): the constraint demands
    # sqrt(1 - 0.05) per 1.5 s of the plant. At tau_1 = 3 s the Euler model's one-step error
    # near the hot target is 5.7 % of d(x, x*), above the 5.1 % contraction demanded per step,
    # so no bound leaves room there: the theory's other remedy, a shorter tau_1, is taken.
    exact_margin: {plant: exact, margin: {enabled: true}}
mpc:
  cost: input_energy           # l = ((T_c - 300 K) / 10 K)^2: coolant away from its supply
  u_ref: [300.0]               # temperature costs chilling or heating energy
  u_scale: [10.0]
  beta: 0.05
  # tau_1 = 1.5 s sees the fast heat exchange; tau_2 = 15 s the slower composition dynamics
  # (residence time V/q = 1 min); k_hat = 4 + 4 * 10 = 44 steps = 1.1 min. beta per segment:
  # 0.05 per 1.5 s is the rate 0.1 per 3 s asks; tau = 0.25 min is certified at beta = 0.3.
  segments: [{tau: 0.025, N: 4, beta: 0.05}, {tau: 0.25, N: 4, beta: 0.3}]
  discretisation: euler
synthesis: {W_degree: 2, L_degree: 4, objective: condition_number, margin: 1.0e-3,
            fallback_degrees: [[4, 6]]}
verification: {grid: 60, random: 2000, pairs: 500, u_grid: 401}
# Solve time against the horizon: MPC(0.025) with N = k_hat; MPC(0.025,0.25) with
# N_2 = N_last, k_hat = 4 + 10 N_2 = 14..64; p = 1, 2, 3 timescales at k_hat = 44 (the middle
# tau = 0.1 min is certified at beta = 0.1). Runs equal to the main run or a baseline are reused.
scaling:
  k_hat: [14, 24, 44, 64]
  N_last: [1, 2, 4, 6]
  timescales:
    - [{tau: 0.025, N: 44, beta: 0.05}]                                          # p = 1: baseline
    - [{tau: 0.025, N: 4, beta: 0.05}, {tau: 0.25, N: 4, beta: 0.3}]             # p = 2: main
    - [{tau: 0.025, N: 4, beta: 0.05}, {tau: 0.1, N: 5, beta: 0.1}, {tau: 0.25, N: 2, beta: 0.3}]
sweep: {beta: [0.05], N2: [2, 4], tau2: [0.1, 0.25]}
