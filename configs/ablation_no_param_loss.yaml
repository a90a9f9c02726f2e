# ablation_no_param_loss: "w/o L^pm" (Tables I-II): no explicit supervision of the pose and
# shape parameters by the weak labels. On real data: --config egopw --set loss.use_param_loss=false
base: synthetic_tiny
loss:
  use_param_loss: false
