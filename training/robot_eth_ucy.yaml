# Robot intent model (kernel, noise, class temperature) fitted on the walkers of EVERY ETH/UCY
# scene: reproduces checkpoints/robot_eth_ucy.pt. Not for the crowd evaluation of these scenes
# (use checkpoints/robot_loo_<scene>.pt there: fitted without the scene it tests).
#   gsc-train fit --config training/robot_eth_ucy.yaml
# Data: GSC_DATA_ROOT (or --data.data_root) must point at the folder holding eth_ucy/.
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
      name: robot_eth_ucy
  callbacks:
    - class_path: gsc_torch.training.robot_module.ExportRobotModel
      init_args:
        path: checkpoints/robot_eth_ucy.pt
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
  test_scene: null   # train on eth, hotel, univ, zara1, zara2, zara3, uni_examples
  data_root: null
  obs_len: 8
  horizon: 12
  dt: 0.4
  include_extras: true
