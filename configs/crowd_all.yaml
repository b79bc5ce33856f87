# Sec. VI / Table I on the five ETH/UCY scenes, the honest protocol (the README's headline):
# every eligible pedestrian window after the first 30 % of its recording is an episode (the
# pedestrian is the operator, the others the crowd). No belief sees any position recorded after t0:
# the human model sees the operator's past 3.2 s; the robot plans from the same position among the
# crowd (forecast by constant velocity from their last two positions) towards the scene's
# destinations learned from the tracks that ended in the first 30 % of the recording, weighted by
# the operator's heading. Paired statistics, clustered by pedestrian. Needs the recordings:
# data_root, or null = env GSC_DATA_ROOT.
#   gsc-eval --config configs/crowd_all.yaml
run_dir: runs/crowd_all
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: crowd_replay
      scenes: [eth, hotel, univ, zara1, zara2]
      obs_len: 8
      horizon: 12
      dt: 0.4
      stride: 1
      min_speed: 0.2
      max_episodes_per_scene: 3000
      crowd_forecast: constant_velocity
      robot_goal: destinations
      destination_split: 0.3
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
    init_args: {human_gain: 0.5}
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
  csc_policy_blend:
    class_path: gsc_torch.PolicyBlendArbiter
    init_args: {threshold: 0.5}
baseline: csc_mixture_blend
gsc: gsc
metrics:   # every threshold is printed in the summary
  person_radius: 0.35
  collision_radii: [0.2, 0.25, 0.3, 0.35, 0.4, 0.5]
  freeze_time: 2.0
  freeze_speed: 0.1
  goal_radius: 0.5
chunk_size: 1024
