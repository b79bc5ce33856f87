# Human intent model trained on your own logs (README "Your own data").
#   python benchmarks/lab_csv.py --out lab        # a stand-in for your tracker's CSV export
#   gsc-train fit --config training/human_logs.yaml
#   gsc-train fit --config training/human_logs.yaml --data.logs='[{path: "bags/*.db3", reader: {topic: /people}}]' --data.test_logs='[day3]'
# data.logs: a list of gsc_torch.data.LogSpec (path or glob, format, unit_scale, time_scale,
# reader settings, resample); every log is resampled onto dt, gaps up to data.max_gap seconds are
# interpolated, longer ones split a track. data.split: leave_one_out (data.test_logs held out),
# lists (data.train_logs / data.test_logs) or time (the last data.test_fraction of every log).
# Writes runs/human_logs/human_model.pt and its generated card runs/human_logs/human_model.md
# (the data, the split, held-out metrics beside constant velocity and a Kalman filter).
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  log_every_n_steps: 1
  num_sanity_val_steps: 0
  enable_progress_bar: true
  enable_model_summary: false
  default_root_dir: runs/human_logs
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs
      name: human_logs
  callbacks:
    - class_path: gsc_torch.training.checkpoint.ExportHumanModel
      init_args:
        path: runs/human_logs/human_model.pt
model:
  model:                # the human model (obs_len, horizon, dt linked from data)
    class_path: gsc_torch.models.HumanIntentModel
    init_args:
      num_modes: 5
      q: 0.03
      r_levels: [1.0e-06, 1.0e-04, 1.0e-03, 4.0e-03, 1.6e-02, 6.4e-02, 2.56e-01]   # m², measurement-noise sd 1 mm to 51 cm
      pos_var: 100.0
      vel_var: 4.0
      max_modes: 5
      prune_threshold: 0.001
      min_speed: 0.2
      goal_blend_time: 1.5
  num_goals: 0
  lbfgs_max_iter: 100
  kmeans_restarts: 3
  kmeans_weighting: metres   # k-means of the mode offsets in metres (squared-speed weights); unit_speed: the earlier initialisation
  seed: 0
data:
  logs:
    - {path: lab/*.csv, unit_scale: 0.001, reader: {columns: {t: stamp, agent: person, x: px_mm, y: py_mm}}}
  split: leave_one_out
  test_logs: [crowds_zara01]
  max_gap: 0.45         # bridge one missing 0.4 s annotation at most
  obs_len: 8
  horizon: 12
  dt: 0.4
