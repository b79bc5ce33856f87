# Human intent model trained on EVERY ETH/UCY scene: reproduces checkpoints/human_eth_ucy.pt.
#   gsc-train fit --config training/human_eth_ucy.yaml
# Data: GSC_DATA_ROOT (or --data.data_root) must point at the folder holding eth_ucy/.
# The run directory (runs/human_eth_ucy/version_N/) receives config.yaml, metrics.csv and the Lightning
# checkpoint; the plain checkpoint (loadable without Lightning) goes to checkpoints/human_eth_ucy.pt.
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  log_every_n_steps: 1
  check_val_every_n_epoch: 1
  num_sanity_val_steps: 0
  enable_progress_bar: true
  enable_model_summary: false
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: human_eth_ucy
  callbacks:
    - class_path: gsc_torch.training.checkpoint.ExportHumanModel
      init_args:
        path: checkpoints/human_eth_ucy.pt
model:
  model:                # the human model (its hyper-parameters; obs_len, horizon, dt linked from data)
    class_path: gsc_torch.models.HumanIntentModel
    init_args:
      num_modes: 5
      q: 0.03           # initial value; fitted (maximum likelihood of the futures) in setup
      r_levels: [1.0e-06, 1.0e-04, 1.0e-03, 4.0e-03, 1.6e-02, 6.4e-02, 2.56e-01]   # m², measurement-noise sd 1 mm to 51 cm
      pos_var: 100.0
      vel_var: 4.0
      max_modes: 5
      prune_threshold: 0.001
      min_speed: 0.2
      goal_blend_time: 1.5
      stationary: true  # the standing regime (nearly constant position), fitted after the modes
      stationary_q: 0.001
  num_goals: 0          # goal modes off: they did not help on leave-one-scene-out ETH/UCY
  goal_radius: 2.0
  lbfgs_max_iter: 100
  kmeans_restarts: 3
  kmeans_weighting: metres   # k-means of the mode offsets in metres (squared-speed weights); unit_speed: the earlier initialisation
  seed: 0
data:
  test_scene: null   # train on eth, hotel, univ, zara1, zara2, zara3, uni_examples
  data_root: null
  obs_len: 8
  horizon: 12
  dt: 0.4
  include_extras: true
  eval_batch_size: 4096
