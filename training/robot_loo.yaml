# Robot intent model (kernel, noise, class temperature), one leave-one-scene-out split of ETH/UCY:
# fitted from the walkers of the training scenes (each one standing in for the platform), never
# from the held-out scene.
#   gsc-train fit --config training/robot_loo.yaml --data.test_scene=hotel
# Data: GSC_DATA_ROOT (or --data.data_root) must point at the folder holding eth_ucy/.
# The run directory (runs/robot_loo/version_N/) receives config.yaml, metrics.csv and
# robot_model.pt; the shipped checkpoints/robot_loo_<scene>.pt are that file for
# --data.test_scene=<scene>, <scene> in eth, hotel, univ, zara1, zara2.
# The planner is the crowd evaluation's (configs/crowd_all.yaml); its horizon and dt must be the
# data module's (checked).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  log_every_n_steps: 1
  num_sanity_val_steps: 0
  limit_val_batches: 0
  enable_checkpointing: false
  enable_progress_bar: false
  enable_model_summary: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: robot_loo
  callbacks:
    - class_path: gsc_torch.training.robot_module.ExportRobotModel
      init_args:
        filename: robot_model.pt
model:
  class_path: gsc_torch.training.robot_module.RobotIntentLightningModule
  init_args:
    model:
      class_path: gsc_torch.models.RobotIntentModel
      init_args:
        temperature: 0.05    # initial values; the four are fitted
        outputscale: 0.1
        noise: 0.0025
        planner:
          class_path: gsc_torch.models.HomotopyPlanner
          init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
    max_problems: 500      # per training scene (seeded subsample)
    max_people: 3
    min_speed: 0.2
    speed_window: 3
    retime: true           # as the crowd evaluation's robot_speed: operator
    kernel_max_iter: 100
    temperature_max_iter: 50
    batch_size: 512
    seed: 0
data:
  test_scene: eth
  data_root: null
  obs_len: 8
  horizon: 12
  dt: 0.4
  include_extras: true
