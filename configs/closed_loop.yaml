# Closed loop (beyond the paper) on real crowds: the platform executes the first waypoint of the
# shared command and replans every step (12 steps, 4.8 s); a simulated operator follows their
# own recorded route by pure pursuit from wherever the platform actually is; the crowd replays
# as recorded. Same metrics, on the executed path. Needs the recordings.
#   gsc-eval --config configs/closed_loop.yaml
run_dir: runs/closed_loop
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.ClosedLoopScenario
    init_args:
      name: closed_loop
      scenes: [eth, hotel, univ, zara1, zara2]
      steps: 12
      lookahead: 1.0
      operator_noise: 0.0
      stride: 4
      max_episodes_per_scene: 40
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode}
  gsc_paper:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: coefficient, coefficient: paper}
  gsc_no_stop:   # the δ-product's best joint mode, without the irreconcilability stop
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: coefficient, agreement_level: 0.0}
  csc_mixture_blend:
    class_path: gsc_torch.MixtureLinearBlendArbiter
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
  csc_policy_blend:
    class_path: gsc_torch.PolicyBlendArbiter
baseline: csc_mixture_blend
gsc: gsc
chunk_size: 100
