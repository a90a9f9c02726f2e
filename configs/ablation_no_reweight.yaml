# ablation_no_reweight: "w/o R" (Tables I-II): no learned reweighting; the lower-body blend
# weight is fixed at w = 0.5. On real data: --config egopw --set model.reweight=fixed
base: synthetic_tiny
model:
  reweight: fixed
  fixed_weight: 0.5
