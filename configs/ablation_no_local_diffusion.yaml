# ablation_no_local_diffusion: "w/o L_l^diff" (Tables I-II): the zoom branch's diffusion
# noise loss is dropped. On real data: --config egopw --set loss.use_local_diffusion_loss=false
base: synthetic_tiny
loss:
  use_local_diffusion_loss: false
