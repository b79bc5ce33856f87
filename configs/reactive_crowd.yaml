# Beyond the paper, a crowd that reacts: a closed loop (12 steps, 4.8 s) in which the people present
# at t0 are simulated by the socialforce package (Helbing & Molnar's social force model in PyTorch)
# from their recorded positions, velocities and destinations, with the platform as an agent they
# avoid. The operator is a social-force agent heading along their own recorded route (their chosen
# side) among the simulated people; the platform executes the shared command. Freezing and
# collisions are behaviour here, not replay artefacts. The human reference is the operator driving
# alone in the same simulated crowd. Needs the recordings.
#   gsc-eval --config configs/reactive_crowd.yaml
run_dir: runs/reactive_crowd
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.ClosedLoopScenario
    init_args:
      name: reactive_crowd
      scenes: [eth, hotel, univ, zara1, zara2]
      crowd: social_force
      steps: 12
      lookahead: 1.0
      stride: 4
      max_episodes_per_scene: 40
      robot_goal: destinations
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode}
  gsc_no_stop:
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
metrics:   # every threshold is printed in the summary
  person_radius: 0.35
  collision_radii: [0.2, 0.25, 0.3, 0.35, 0.4, 0.5]
  freeze_time: 2.0
  freeze_speed: 0.1
  goal_radius: 0.5
chunk_size: 100
