$schema: "https://json-schema.org/draft/2020-12/schema"
title: ccmpc study configuration
description: >
  The contraction-constrained multi-timescale MPC study (McCloy, Wei & Bao). Units are those of
  the process (plant.model): for the paper's coupled tanks levels in cm, time in s, pump voltage
  in V; for the CSTR concentration in mol/L, temperatures in K, time in min.
type: object
additionalProperties: false
required: [plant, bounds, region, scenario, mpc, sweep]
$defs:
  posnum: {type: number, exclusiveMinimum: 0}
  interval:
    type: array
    minItems: 2
    maxItems: 2
    items: {type: number}
  box:
    type: array
    minItems: 1
    items: {$ref: "#/$defs/interval"}
  vector:
    type: array
    minItems: 1
    items: {type: number}
  target_vector:
    type: array
    minItems: 1
    items: {type: [number, "null"]}
    description: "an equilibrium; null components are completed by the process (complete_target)"
  beta: {type: number, exclusiveMinimum: 0, maximum: 1}
  segment:
    type: object
    additionalProperties: false
    required: [tau, N]
    properties:
      tau: {$ref: "#/$defs/posnum", description: "time interval tau_i (process time unit)"}
      N: {type: integer, minimum: 1, description: "number of predicted steps N_i"}
      beta: {$ref: "#/$defs/beta", description: "contraction rate of this segment (default mpc.beta)"}
  targets:
    type: array
    minItems: 1
    description: "equilibrium targets, each revealed when it takes effect at t (first at t = 0)"
    items:
      type: object
      additionalProperties: false
      required: [t, x]
      properties:
        t: {type: number, minimum: 0}
        x: {$ref: "#/$defs/target_vector"}
  price:
    type: array
    minItems: 1
    description: >
      a known price profile p(t), piecewise constant: each entry's p holds from its t until the
      next entry's (first at t = 0, times increasing). The MPC then minimises the priced cost
      sum_j pbar_j (tau_j / tau_Delta) l(x_j, u_j), pbar_j the mean price over predicted step
      j's own interval (ccmpc.economics); without a price, (multi_cost) as in the paper
    items:
      type: object
      additionalProperties: false
      required: [t, p]
      properties:
        t: {type: number, minimum: 0}
        p: {$ref: "#/$defs/posnum"}
  scenario:
    type: object
    additionalProperties: false
    required: [x0, t_end, targets]
    properties:
      x0: {$ref: "#/$defs/vector"}
      t_end: {$ref: "#/$defs/posnum"}
      targets: {$ref: "#/$defs/targets"}
      price: {$ref: "#/$defs/price"}
  named_scenario:
    type: object
    additionalProperties: false
    required: [x0, t_end, targets]
    description: "a scenario (the shape of scenario) and the base runs that use it"
    properties:
      x0: {$ref: "#/$defs/vector"}
      t_end: {$ref: "#/$defs/posnum"}
      targets: {$ref: "#/$defs/targets"}
      price: {$ref: "#/$defs/price"}
      runs:
        type: array
        minItems: 1
        uniqueItems: true
        default: [main]
        description: >
          the base runs simulated on this scenario: main, baseline-<name> of a configured
          baseline, and sweep (every sweep point); each is the closed-loop run
          scenario-<id>/<base run> (scenario-<id>/sweep/<point> for the sweep)
        items: {type: string, pattern: "^(main|baseline-[a-z_]+|sweep)$"}
  margin:
    type: object
    additionalProperties: false
    description: >
      the model-error margin of the first step's contraction constraint
      (ccmpc.control.settings.MarginSettings): tightened by the metric's certified one-step
      bound d(x+_plant, x+_model) <= Gamma_x d(x, x*) + Gamma_u |u - u*| so that the plant,
      not only the model, contracts
    properties:
      enabled: {type: boolean, default: false,
                description: "tighten the first step's constraint (off: the paper's formulation)"}
      constraint_beta: {oneOf: [{$ref: "#/$defs/beta"}, {type: "null"}], default: null,
                        description: "the rate sqrt(1 - beta_c) the tightened constraint demands of the plant (null: the segment's beta); above beta it leaves room for a declared disturbance"}
      metric_beta: {oneOf: [{$ref: "#/$defs/beta"}, {type: "null"}], default: null,
                    description: "synthesise the first segment's metric for this beta (a faster certified rate than demanded: room for the margin); null: the segment's own"}
      disturbance_bound: {oneOf: [{type: array, minItems: 1, items: {type: number, minimum: 0}}, {type: "null"}],
                          default: null,
                          description: "declared bound |w_i| <= wbar_i of an additive disturbance of the vector field (state units per time unit), checked against the case's disturbance"}
  robustness_case:
    type: object
    additionalProperties: false
    description: >
      a perturbation of the paper's scenario: the plant's discretisation, an unmeasured step in
      plant parameters and Gaussian measurement noise (seeded); the MPC still predicts with
      mpc.discretisation and the nominal parameters
    properties:
      plant: {type: string, enum: [euler, exact], default: exact,
              description: "the plant's discretisation in this run (exact: the ODE integrated)"}
      margin: {$ref: "#/$defs/margin", description: "the MPC's model-error margin in this case's runs (overrides mpc.margin)"}
      disturbance:
        type: object
        additionalProperties: false
        required: [t]
        minProperties: 2
        description: >
          from time t on (unknown to the MPC): the plant's parameters params, and/or a constant
          rate added to the plant's vector field, x' = f_c(x) + B_c u + rate (an unmeasured
          inflow or outflow, one value per state in state units per time unit)
        properties:
          t: {type: number, minimum: 0}
          params: {type: object, minProperties: 1}
          rate: {type: array, minItems: 1, items: {type: number}}
      noise_std:
        description: "standard deviation of the measurement noise, one per state or one for all"
        oneOf:
          - {type: number, minimum: 0}
          - {type: array, minItems: 1, items: {type: number, minimum: 0}}
      seed: {type: integer, minimum: 0, default: 0, description: "seed of the noise"}
properties:
  workdir:
    type: string
    minLength: 1
    default: "."
    description: >
      the study's own directory (Snakemake workdir): results/, logs/, benchmarks/ and .snakemake/
      live under it, so studies of different processes share a checkout without overwriting. A
      path relative to the checkout (the Snakefile's directory) and inside it: neither absolute
      nor with '..', nor a symlink leading out (unless allow_external_workdir)
  allow_external_workdir:
    type: boolean
    default: false
    description: >
      allow a workdir outside the checkout (absolute, with '..' or through a symlink); make clean
      does not clean it
  plant:
    type: object
    additionalProperties: false
    required: [model]
    properties:
      model:
        type: string
        description: >
          the process's name (Process.name): a shipped one (coupled_tanks, cstr, quadtank), one
          that plant.module defines, or one an installed package provides (entry point group
          ccmpc.processes)
      module:
        type: string
        minLength: 1
        description: >
          the user's process module, imported by every job before plant.model is looked up: a
          .py file (absolute, or relative to the directory of the config file that names it;
          the jobs see it resolved) or an importable module name (pkg.processes). Its source file
          is part of the code hash of the jobs that build the process (synthesis, verification,
          simulation): any change of it reruns them
      params: {type: object, default: {},
               description: "process parameters, validated by the process's own PARAMS_SCHEMA"}
      discretisation: {type: string, enum: [euler, exact], default: euler}
      dt: {$ref: "#/$defs/posnum", default: 1.0, description: "tau_Delta, sampling period (process time unit)"}
  bounds:
    type: object
    additionalProperties: false
    required: [x, u]
    properties:
      x: {$ref: "#/$defs/box"}
      u: {$ref: "#/$defs/box"}
  region:
    type: object
    additionalProperties: false
    required: [x]
    properties:
      x: {$ref: "#/$defs/box", description: "contraction region (synthesis and verification)"}
  scenario:
    $ref: "#/$defs/scenario"
    description: "the paper's closed-loop scenario, run by main, the baselines, sweep and scaling"
  scenarios:
    type: object
    default: {}
    description: >
      additional named scenarios: id (lowercase identifier) -> a scenario of the shape of
      scenario plus runs, the base runs that use it (run ids scenario-<id>/<base run>)
    propertyNames: {pattern: "^[a-z][a-z0-9_]*$"}
    additionalProperties: {$ref: "#/$defs/named_scenario"}
  mpc:
    type: object
    additionalProperties: false
    required: [cost, beta, segments]
    properties:
      cost: {type: string, enum: [input_energy],
             description: "l = |(u - u_ref) / u_scale|^2 per predicted step (the paper: ||u||^2)"}
      u_ref: {$ref: "#/$defs/vector", description: "reference input of the cost (default 0)"}
      u_scale: {type: array, minItems: 1, items: {$ref: "#/$defs/posnum"},
                description: "scale of the input in the cost (default 1)"}
      beta: {$ref: "#/$defs/beta"}
      segments: {type: array, minItems: 1, items: {$ref: "#/$defs/segment"}}
      discretisation: {type: string, enum: [euler, exact], default: euler,
                       description: "prediction model, chosen independently of the plant"}
      geodesic_degree: {type: integer, minimum: 2, maximum: 32, default: 6,
                        description: "degree of the paths of the MPC's own (implicit) distance; the audit has its own, audit.geodesic_degree"}
      penalty: {$ref: "#/$defs/posnum", default: 1.0e+4,
                description: "exact-penalty weight on the relative contraction-constraint slacks"}
      max_iter: {type: integer, minimum: 1, default: 200, description: "IPOPT's iteration limit"}
      plan_constraints: {type: string, enum: [absolute, relative], default: relative,
                         description: "later contraction constraints relative to d_1(x_k, x*)^2 (the solver's tolerance is relative: sound near the target), or in energy units"}
      nlp_solver: {type: string, enum: [auto, ipopt, sqpmethod], default: auto,
                   description: "the general NLP solver of cold steps (first step, a new target, relaxed or failed steps) and of warm steps that the Newton step does not verify: sqpmethod (CasADi's exact-Hessian SQP with its qrqp QP solver), with IPOPT where it fails; ipopt alone; or auto, the SQP for NLPs of at most 100 variables plus constraints (the multi-timescale MPCs), IPOPT above (a long single-timescale horizon)"}
      newton: {type: boolean, default: true,
               description: "warm steps: Newton on the KKT system with the previous active set, verified, else IPOPT (ccmpc.control.kkt)"}
      formulation:
        type: string
        enum: [implicit]
        default: implicit
        description: "how the contraction distances enter the NLP: implicit (d_i^2 of every predicted state by the region-boxed geodesic solver, an implicit function with IFT derivatives: ccmpc.control.mpc); the former paths formulation is bench/paths_mpc.py"
      margin: {$ref: "#/$defs/margin", default: {}}
  baselines:
    type: array
    default: [single_timescale, short_horizon, unconstrained, contraction_controller]
    uniqueItems: true
    description: >
      single_timescale: MPC(tau_Delta) with the main MPC's k_hat (equal lookahead);
      short_horizon: MPC(tau_Delta) with N = sum_i N_i, the main MPC's number of decisions
      (equal solve effort, lookahead N tau_Delta); unconstrained: the economic MPC without
      contraction constraints; contraction_controller: (ctl int taus) alone
    items: {type: string, enum: [single_timescale, short_horizon, unconstrained,
                                 contraction_controller]}
  robustness:
    type: object
    additionalProperties: false
    default: {}
    description: >
      model mismatch, disturbances and noise: every base run in runs repeated on the paper's
      scenario under every case, as the run robust-<case>/<base run> (table robustness.csv)
    properties:
      runs:
        type: array
        minItems: 1
        uniqueItems: true
        default: [main]
        items: {type: string, pattern: "^(main|baseline-[a-z_]+)$"}
      cases:
        type: object
        default: {}
        propertyNames: {pattern: "^[a-z][a-z0-9_]*$"}
        additionalProperties: {$ref: "#/$defs/robustness_case"}
  synthesis:
    type: object
    additionalProperties: false
    default: {}
    properties:
      W_degree: {type: integer, minimum: 0, maximum: 6, default: 2,
                 description: "degree of W in the states u does not move (tanks: x2; CSTR: c_A)"}
      L_degree: {type: integer, minimum: 0, maximum: 8, default: 4,
                 description: "degree of L in the route coordinates z (tanks: sqrt(x))"}
      objective: {type: string, enum: [condition_number, L_norm], default: condition_number}
      margin: {$ref: "#/$defs/posnum", default: 1.0e-3, description: "strictness margin r"}
      L_form: {type: string, enum: [polynomial, rational], default: polynomial,
               description: "L(z) polynomial, or Lt(z) / (a b), the congruence factors (tanks: z1 z2)"}
      basis: {type: string, enum: [newton, full], default: newton,
              description: "Gram bases: block-wise Newton polytope (smaller) or full"}
      w_lo: {$ref: "#/$defs/posnum", default: 1.0, description: "W >= w_lo I on the region"}
      polish: {type: string, enum: [always, needed, never], default: always,
               description: "re-solve with the objective relaxed for an interior certificate"}
      objective_slack: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0.01}
      fallback_degrees:
        type: array
        default: []
        description: "[W_degree, L_degree] pairs tried in order when the main degrees fail"
        items:
          type: array
          minItems: 2
          maxItems: 2
          items: {type: integer, minimum: 0, maximum: 10}
      bounds_grid: {type: integer, minimum: 3, default: 2001}
      check_grid: {type: integer, minimum: 2, default: 101}
      solver: {type: object, default: {}, description: "Clarabel settings passed through"}
  model_error:
    type: object
    additionalProperties: false
    default: {}
    description: >
      the certified one-step model-error bound of every metric (ccmpc.synthesis.model_error):
      the Euler model against the ODE's flow, cellwise over the region, stored in the metric
      artifact and re-checked by verification on fresh samples of the true plant
    properties:
      cells: {type: integer, minimum: 1, maximum: 64, default: 24, description: "cells per state of the region's grid"}
      z_samples: {type: integer, minimum: 2, maximum: 9, default: 3, description: "samples per axis of a cell"}
      u_samples: {type: integer, minimum: 2, maximum: 41, default: 5, description: "samples per input of U"}
      w_samples: {type: integer, minimum: 1, maximum: 41, default: 9, description: "samples per axis of W's states (where the metric is evaluated at x+)"}
      lipschitz_factor: {type: number, minimum: 1, default: 2.0, description: "safety factor on the estimated Lipschitz constants of the covering correction"}
      recheck_samples: {type: integer, minimum: 0, default: 400, description: "fresh random (x, x*, u) samples of the true plant in verification"}
  verification:
    type: object
    additionalProperties: false
    default: {}
    properties:
      grid: {type: integer, minimum: 2, default: 80, description: "grid points per state axis"}
      random: {type: integer, minimum: 0, default: 4000, description: "extra random states"}
      pairs: {type: integer, minimum: 1, default: 1000, description: "sampled (x, x*) pairs"}
      u_grid: {type: integer, minimum: 2, default: 401, description: "inputs searched in U"}
      seed: {type: integer, minimum: 0, default: 0}
  audit:
    type: object
    additionalProperties: false
    default: {}
    properties:
      geodesic_degree: {type: integer, minimum: 2, maximum: 48, default: 16}
  scaling:
    type: object
    additionalProperties: false
    default: {}
    description: >
      the solve-time scaling study (results/tables/solve_time_scaling.csv and .png): solve time
      against k_hat for the single- and multi-timescale MPC, and against the number of
      timescales p at a fixed k_hat. A point that is the same closed loop as another run (main,
      a baseline, a sweep run) reuses that run.
    properties:
      k_hat:
        type: array
        default: [6, 11, 21, 31, 51, 101]
        uniqueItems: true
        items: {type: integer, minimum: 1}
        description: >
          horizons of the single-timescale MPC(tau_Delta), N = k_hat steps of plant.dt (runs
          scaling/single-k<k>; the single_timescale baseline's k_hat is added when configured)
      N_last:
        type: array
        default: [1, 2, 3, 5, 10]
        uniqueItems: true
        items: {type: integer, minimum: 1}
        description: >
          the multi-timescale series: mpc.segments with the last segment's N set to each value,
          k_hat = sum_i N_i tau_i / tau_Delta (runs scaling/multi-k<k>; the main MPC is added);
          needs at least two mpc.segments
      timescales:
        type: array
        default: []
        description: >
          the timescale-count series: lists of segments (tau_1 = plant.dt, taus increasing,
          whole multiples of plant.dt; beta defaults to mpc.beta), all with the same k_hat, one
          point at p = the list's length each (runs scaling/p<p>-k<k>-<N>x<tau>_...)
        items: {type: array, minItems: 1, items: {$ref: "#/$defs/segment"}}
  sweep:
    type: object
    additionalProperties: false
    required: [beta, N2, tau2]
    properties:
      beta: {type: array, minItems: 1, uniqueItems: true, items: {$ref: "#/$defs/beta"}}
      N1: {type: array, minItems: 1, uniqueItems: true, items: {type: integer, minimum: 1}}
      N2: {type: array, minItems: 1, uniqueItems: true, items: {type: integer, minimum: 1}}
      tau1: {type: array, minItems: 1, uniqueItems: true, items: {$ref: "#/$defs/posnum"}}
      tau2: {type: array, minItems: 1, uniqueItems: true, items: {$ref: "#/$defs/posnum"}}
