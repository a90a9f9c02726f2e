# ablation_no_local: "w/o D_l" (Tables I-II): no zoom branch; the pose comes from the global
# feature alone. On real data: --config egopw --set model.use_local_branch=false
base: synthetic_tiny
model:
  use_local_branch: false
