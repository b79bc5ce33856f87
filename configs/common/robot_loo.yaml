# The robot belief: the homotopy planner's classes as GP modes, with the class temperature and the
# kernel's lengthscale, outputscale and noise fitted on recorded walkers — each ETH/UCY scene gets
# the values fitted without it (training/robot_loo.yaml --data.test_scene=<scene>; card
# models/robot_eth_ucy.md). Used by the crowd configs as
#   robot_model: common/robot_loo.yaml      (a path relative to the config that names it)
class_path: gsc_torch.evaluation.LeaveOneSceneOutRobotModel
init_args:
  checkpoints:
    eth: checkpoints/robot_loo_eth.pt
    hotel: checkpoints/robot_loo_hotel.pt
    univ: checkpoints/robot_loo_univ.pt
    zara1: checkpoints/robot_loo_zara1.pt
    zara2: checkpoints/robot_loo_zara2.pt
  planner:
    class_path: gsc_torch.models.HomotopyPlanner
    init_args: {horizon: 12, dt: 0.4, max_speed: 1.8, num_candidates: 16, iterations: 30}
