# Crowd replay on your own logs (README "Your own data"): every pedestrian of the held-out log is
# the operator in turn; the human belief comes from the model you trained without that log.
#   python benchmarks/lab_csv.py --out lab       # a stand-in for your tracker's CSV export
#   gsc-train fit --config training/human_logs.yaml
#   gsc-eval --config configs/crowd_logs.yaml
# Point logs: at your files (path or glob, format, units, reader settings: gsc_torch.data.LogSpec)
# and human_model.path at your checkpoint. Destinations are learned from the tracks that end in
# the first 30 % of each log (no episode starts there).
run_dir: runs/crowd_logs
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: crowd_replay
      scenes: []
      logs:
        - {path: lab/crowds_zara01.csv, unit_scale: 0.001, reader: {columns: {t: stamp, agent: person, x: px_mm, y: py_mm}}}
      max_gap: 0.45
      stride: 4
      max_episodes_per_scene: null
      human_model:   # trained on the other logs (training/human_logs.yaml holds crowds_zara01 out)
        class_path: gsc_torch.evaluation.HumanCheckpoint
        init_args: {path: runs/human_logs/human_model.pt}
      robot_speed: operator
      robot_model:   # the values fitted on recorded walkers; for your own logs: checkpoints/robot_eth_ucy.pt
        class_path: gsc_torch.models.RobotIntentModel
        init_args:
          checkpoint: checkpoints/robot_loo_zara1.pt   # the stand-in log is zara1: the fit without it
          planner:
            class_path: gsc_torch.models.HomotopyPlanner
            init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode}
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
baseline: csc_mixture_blend
gsc: gsc
chunk_size: 256
