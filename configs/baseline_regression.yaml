# baseline_regression: the direct-regression baseline: both diffusion models replaced by MLP
# regressors on the same features, same losses otherwise. `egohmr demo` trains it beside
# EgoHMR with the same budget. On real data: --config egopw --set model.head=regression
base: synthetic_tiny
model:
  head: regression
