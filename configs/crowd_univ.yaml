# Sec. VI / Table I on one real crowd, ETH/UCY scene 'univ': every eligible pedestrian window is an
# episode (the pedestrian is the operator, the others the crowd, the robot plans
# from the same position). Needs the recordings: data_root, or null = env GSC_DATA_ROOT.
#   gsc-eval --config configs/crowd_univ.yaml
run_dir: runs/crowd_univ
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: crowd_replay
      scenes: [univ]
      obs_len: 8
      horizon: 12
      dt: 0.4
      stride: 1
      min_speed: 0.2
      max_episodes_per_scene: 4000
      crowd_forecast: constant_velocity
      human_model:   # leave-one-scene-out model: trained without univ (out-of-sample here)
        class_path: gsc_torch.evaluation.HumanCheckpoint
        init_args: {path: checkpoints/human_loo_univ.pt}
      robot_speed: operator
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          noise: 0.0025  # (5 cm)^2 white noise: the smooth RBF prior alone is near singular
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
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
metrics:
  person_radius: 0.35
  deadlock_time: 2.0
  deadlock_progress: 0.2
  goal_radius: 0.5
chunk_size: 2048
