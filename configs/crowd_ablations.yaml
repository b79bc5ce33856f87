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
      human_model:   # out of sample everywhere: each scene gets the model trained without it
        class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
        init_args:
          paths:
            eth: checkpoints/human_loo_eth.pt
            hotel: checkpoints/human_loo_hotel.pt
            univ: checkpoints/human_loo_univ.pt
            zara1: checkpoints/human_loo_zara1.pt
            zara2: checkpoints/human_loo_zara2.pt
      robot_speed: operator
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          noise: 0.0025  # (5 cm)^2 white noise: the smooth RBF prior alone is near singular
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_destination_known
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: destination_known
      human_model:   # out of sample everywhere: each scene gets the model trained without it
        class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
        init_args:
          paths:
            eth: checkpoints/human_loo_eth.pt
            hotel: checkpoints/human_loo_hotel.pt
            univ: checkpoints/human_loo_univ.pt
            zara1: checkpoints/human_loo_zara1.pt
            zara2: checkpoints/human_loo_zara2.pt
      robot_speed: operator
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          noise: 0.0025  # (5 cm)^2 white noise: the smooth RBF prior alone is near singular
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_constant_velocity
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: constant_velocity
      human_model:   # out of sample everywhere: each scene gets the model trained without it
        class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
        init_args:
          paths:
            eth: checkpoints/human_loo_eth.pt
            hotel: checkpoints/human_loo_hotel.pt
            univ: checkpoints/human_loo_univ.pt
            zara1: checkpoints/human_loo_zara1.pt
            zara2: checkpoints/human_loo_zara2.pt
      robot_speed: operator
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          noise: 0.0025  # (5 cm)^2 white noise: the smooth RBF prior alone is near singular
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_recorded_future
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: constant_velocity
      robot_goal: recorded_future
      human_model:   # out of sample everywhere: each scene gets the model trained without it
        class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
        init_args:
          paths:
            eth: checkpoints/human_loo_eth.pt
            hotel: checkpoints/human_loo_hotel.pt
            univ: checkpoints/human_loo_univ.pt
            zara1: checkpoints/human_loo_zara1.pt
            zara2: checkpoints/human_loo_zara2.pt
      robot_speed: operator
      robot_model:
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          noise: 0.0025  # (5 cm)^2 white noise: the smooth RBF prior alone is near singular
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: goal_crowd_oracle
      scenes: [eth, hotel, univ, zara1, zara2]
      stride: 2
      max_episodes_per_scene: 600
      crowd_forecast: recorded
      robot_goal: destinations
      human_model:   # out of sample everywhere: each scene gets the model trained without it
        class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
        init_args:
          paths:
            eth: checkpoints/human_loo_eth.pt
            hotel: checkpoints/human_loo_hotel.pt
            univ: checkpoints/human_loo_univ.pt
            zara1: checkpoints/human_loo_zara1.pt
            zara2: checkpoints/human_loo_zara2.pt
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
