# What the robot is told, one change at a time (same episodes as configs/crowd_all.yaml, a subset
# of each scene): the honest default (learned destinations) beside
#   destination_known  - the end of the operator's whole track (task-level knowledge a user may give)
#   constant_velocity  - the operator's recent velocity extrapolated over the horizon
#   recorded_future    - ORACLE: the operator's recorded position one horizon ahead (v0.1's protocol)
#   crowd_oracle       - learned destinations, but the crowd's recorded future instead of its forecast (ORACLE)
#   gsc-eval --config configs/crowd_ablations.yaml
run_dir: runs/crowd_ablations
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_destinations
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: destinations
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_destination_known
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: destination_known
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_constant_velocity
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: constant_velocity
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_recorded_future
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: recorded_future
      human_model: common/human_loo.yaml   # each scene: the model trained without it
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_crowd_oracle
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: recorded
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
baseline: csc_mixture_blend
gsc: gsc
metrics:   # every threshold is printed in the summary
  person_radius: 0.35
  collision_radii: [0.2, 0.25, 0.3, 0.35, 0.4, 0.5]
  freeze_time: 2.0
  freeze_speed: 0.1
  goal_radius: 0.5
chunk_size: 1024
