# Sensitivity of C_CSC - C_GSC to the three settings a reviewer asks about, on a subset of the five
# scenes: GSC's agreement level (one GSC arbiter per level, on the default protocol, the first
# scenario -> plots/sweep_agreement.png), the
# collision radius (recomputed from the records -> plots/sweep_radius_*.png), and the error of the
# robot's goal (destination known plus N(0, s^2) per axis, one scenario per s -> plots/sweep_goal_noise.png).
#   gsc-eval --config configs/sweep.yaml
run_dir: runs/sweep
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: default
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 4
      max_episodes_per_scene: 300
      robot_goal: destinations
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_noise_0.0
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 4
      max_episodes_per_scene: 300
      robot_goal: destination_known
      goal_noise: 0.0
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_noise_0.5
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 4
      max_episodes_per_scene: 300
      robot_goal: destination_known
      goal_noise: 0.5
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_noise_1.0
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 4
      max_episodes_per_scene: 300
      robot_goal: destination_known
      goal_noise: 1.0
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_noise_2.0
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 4
      max_episodes_per_scene: 300
      robot_goal: destination_known
      goal_noise: 2.0
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
arbiters:
  gsc:   # the default agreement level, 1e-4
    class_path: gsc_torch.GSCArbiter
  gsc_a1e-8:
    class_path: gsc_torch.GSCArbiter
    init_args: {agreement_level: 1.0e-8}
  gsc_a1e-6:
    class_path: gsc_torch.GSCArbiter
    init_args: {agreement_level: 1.0e-6}
  gsc_a1e-2:
    class_path: gsc_torch.GSCArbiter
    init_args: {agreement_level: 0.01}
  gsc_a1e-1:
    class_path: gsc_torch.GSCArbiter
    init_args: {agreement_level: 0.1}
  csc_mixture_blend:
    class_path: gsc_torch.MixtureLinearBlendArbiter
baseline: csc_mixture_blend
gsc: gsc
metrics:   # every threshold is printed in the summary
  person_radius: 0.35
  collision_radii: [0.2, 0.25, 0.3, 0.35, 0.4, 0.5]
  freeze_time: 2.0
  freeze_speed: 0.1
  goal_radius: 0.5
chunk_size: 1024
