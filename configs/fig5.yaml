# The paper's Fig. 5 (Sec. V): a static obstacle ahead; the human prefers left (0.8) over right
# (0.2), the robot right (0.6) over left (0.4). Classical shared control fuses the two arg max
# modes (human L, robot R) into a path through the obstacle; GSC keeps the agreeing L-L and R-R
# joint modes and goes left. Closed-form beliefs: no data, no training, a few seconds.
#   gsc-eval --config configs/fig5.yaml
run_dir: runs/fig5
scenarios:
  - class_path: gsc_torch.evaluation.ObstacleForkScenario
    init_args:
      name: fig5
      human_weights: [0.8, 0.2]
      robot_weights: [0.4, 0.6]
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode}
  gsc_paper:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: coefficient, coefficient: paper}
  csc_mixture_blend:
    class_path: gsc_torch.MixtureLinearBlendArbiter
  csc_linear_blend:
    class_path: gsc_torch.LinearBlendArbiter
    init_args: {human_gain: 0.5}
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
  csc_policy_blend:
    class_path: gsc_torch.PolicyBlendArbiter
    init_args: {threshold: 0.5}
baseline: csc_mixture_blend
gsc: gsc
timing_repeats: 20
seeds: [0]
metrics:
  person_radius: 0.35
  platform_radius: 0.3
