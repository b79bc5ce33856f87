# Degraded teleoperation on real crowds: the operator's measurements reach the platform over an
# unreliable link: each is lost with probability `dropout` and the newest `delay` have not
# arrived yet. The human model runs on the gaps; the robot knows its own position. One episode
# per pedestrian window and seed. Needs the recordings (data_root or env GSC_DATA_ROOT).
#   gsc-eval --config configs/degraded_teleop.yaml
run_dir: runs/degraded_teleop
data_root: null
seeds: [0, 1]
scenarios:
  - class_path: gsc_torch.evaluation.DegradedTeleopScenario
    init_args:
      name: degraded
      scenes: [eth, hotel, univ, zara1, zara2]
      dropout: 0.3
      delay: 2
      stride: 2
      max_episodes_per_scene: 500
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
  csc_linear_blend:
    class_path: gsc_torch.LinearBlendArbiter
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
  csc_policy_blend:
    class_path: gsc_torch.PolicyBlendArbiter
baseline: csc_mixture_blend
gsc: gsc
chunk_size: 2048
