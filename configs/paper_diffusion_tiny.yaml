# paper_diffusion_tiny: the demo model with the paper's diffusion setting instead of the demo's
# (the learning-curve experiment of docs/learning_curves.md): the paper's beta schedule and
# variance, eps prediction (Eq. 6), Eq. 7 as printed (no clipping); everything else, the loss
# weights included, as synthetic_tiny. configs/egopw.yaml and echp.yaml use this setting.
base: synthetic_tiny
model:
  schedule: paper
  variance: beta
  prediction: eps
  clip_denoised: 0.0
