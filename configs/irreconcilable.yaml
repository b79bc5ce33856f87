# Sec. V, the irreconcilable case: the human only wants left (w_L = 1), the robot only right
# (w_R = 1). No pair of modes agrees, the δ-product has (numerically) no mass: GSC stops and
# holds the platform in place; every classical arbiter still moves (the blends into the
# obstacle). Closed-form beliefs: no data, no training.
#   gsc-eval --config configs/irreconcilable.yaml
run_dir: runs/irreconcilable
scenarios:
  - class_path: gsc_torch.evaluation.ObstacleForkScenario
    init_args:
      name: irreconcilable
      human_weights: [1.0, 0.0]
      robot_weights: [0.0, 1.0]
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode, agreement_level: 1.0e-4}
  csc_mixture_blend:
    class_path: gsc_torch.MixtureLinearBlendArbiter
  csc_linear_blend:
    class_path: gsc_torch.LinearBlendArbiter
    init_args: {human_gain: 0.5}
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
  csc_policy_blend:
    class_path: gsc_torch.PolicyBlendArbiter
baseline: csc_mixture_blend
gsc: gsc
timing_repeats: 20
