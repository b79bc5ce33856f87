# Small crowd replay on the real ETH/UCY data (zara1, 96 episodes): the CI end-to-end check.
# Needs the recordings: data_root below, or null to read the environment variable GSC_DATA_ROOT.
#   gsc-eval --config configs/ci_crowd_small.yaml
run_dir: runs/ci_crowd_small
data_root: null
scenarios:
  - class_path: gsc_torch.evaluation.CrowdReplayScenario
    init_args:
      name: crowd_replay
      scenes: [zara1]
      stride: 4
      max_episodes_per_scene: 96
      human_model:   # the leave-one-scene-out model trained without zara1 (out of sample)
        class_path: gsc_torch.evaluation.HumanCheckpoint
        init_args: {path: checkpoints/human_loo_zara1.pt}
      robot_speed: operator
      robot_model: common/robot_loo.yaml   # each scene: the values fitted without it
arbiters:
  gsc:
    class_path: gsc_torch.GSCArbiter
    init_args: {argmax: mode}
  csc_mixture_blend:
    class_path: gsc_torch.MixtureLinearBlendArbiter
  csc_switching:
    class_path: gsc_torch.SwitchingArbiter
baseline: csc_mixture_blend
gsc: gsc
chunk_size: 32
plot_examples: 1
