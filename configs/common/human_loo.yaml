# The human belief, out of sample everywhere: each ETH/UCY scene gets the human model trained
# without it (training/human_loo.yaml --data.test_scene=<scene>). Used by the crowd configs as
#   human_model: common/human_loo.yaml      (a path relative to the config that names it)
class_path: gsc_torch.evaluation.LeaveOneSceneOutHumanModel
init_args:
  paths:
    eth: checkpoints/human_loo_eth.pt
    hotel: checkpoints/human_loo_hotel.pt
    univ: checkpoints/human_loo_univ.pt
    zara1: checkpoints/human_loo_zara1.pt
    zara2: checkpoints/human_loo_zara2.pt
