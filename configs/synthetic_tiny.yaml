# synthetic_tiny: the README demo. A small EgoHMR (same architecture, narrow ResNets and
# denoisers, 64 px images) on a small synthetic benchmark; trains in minutes on 2 CPU cores.
#
#   egohmr demo                                   # does all of this and prints the table
#   egohmr synth --config synthetic_tiny          # writes data/synthetic_tiny
#   egohmr train --config synthetic_tiny --workdir runs/tiny
#   egohmr evaluate runs/tiny --mean-pose
synth:
  # Many subjects in short clips: with 8 subjects in 20-frame clips the direct regression
  # reached 50 mm on training frames and 122 mm on the unseen test subjects (mean pose: 125).
  seed: 0
  subjects_train: 48
  subjects_val: 1
  subjects_test: 2
  frames_train: 6000
  frames_val: 100
  frames_test: 300
  frame_size: 128
  seq_len: 5
data:
  dataset: synthetic
  root: data/synthetic_tiny
  image_size: 64
  zoom_size: 32
  zoom_fraction: 0.5
  normalize: minmax
  worker_count: 0
model:
  encoder_stage_sizes: [1, 1, 1, 1]
  encoder_width: 16
  pose_proj: 64
  feature_proj: 128
  time_embed: 32
  time_hidden: 64
  time_proj: 64
  denoiser_width: 256
  num_stages: 2
  num_groups: 8
  dropout: 0.1
  head_hidden: 128
  regression_width: 256
  regression_stages: 2
  # flax's BatchNorm under autodiff, as in the results the docs report: the fused VJP (the
  # default) rounds the gradients differently (a few ulp), and 800 steps turn that into
  # another run, as with train.optimizer_layout below.
  encoder_norm: flax
  # Lax 3x3 convolutions on every map, as in those results: "auto" would compute the ones onto
  # maps of 4x4 pixels or fewer as im2col matmuls (faster, rounded differently).
  encoder_conv: matmul1x1
  # The denoisers' kernel gradients as T products added up, as in those results: "stacked"
  # (the default) forms each as one product over the chain's steps, rounded differently.
  denoiser_weight_grads: per_step
  # The diffusion settings of this demo, not the paper's (configs/egopw.yaml keeps those).
  # Measured on one 4,000-frame set, 600 steps, PA-MPJPE (a) / (b) on the test subjects, mean
  # pose 114.2 mm, direct regression 99.2 mm:
  #   paper schedule, eps prediction (Eq. 6-7 as printed)                  164.7 / 122.7
  #   linear 1e-4..0.5 (alpha_bar_T 0.04), posterior variance, eps, clip 1  139.2 / 112.5
  #   the same, x0 prediction, no clip                                       102.7 / 102.6
  # With the paper's alpha_bar_T ~ 0.90 the chain starts far from anything the noise loss
  # trains on, and eps prediction needs eps gains of ~100 near t = 1; predicting the clean pose
  # lets a short training reach a sharp, accurate sampler. Learning curves to 5,000 steps over
  # 3 seeds (docs/learning_curves.md, `paper_diffusion_tiny`): the paper's setting is 50-70 mm
  # behind up to 1,000 steps and 6 mm behind at 5,000, so the demo's 800 steps keep x0.
  schedule: linear
  beta_end: 0.5
  variance: posterior
  prediction: x0
loss:
  # The authors' parameter-loss weights (1e-3, 1e-3, 5e-4) leave the orthonormal term in
  # charge for the few hundred steps a CPU affords: after 300 steps the body-pose loss had
  # only fallen from 135 to 104. At 100x it reached 7.3 by step 1500 (same data, lr 1e-3).
  # The paper configs (egopw, echp) keep the authors' weights.
  global_orient: 1.0e-1
  body_pose: 1.0e-1
  betas: 5.0e-2
train:
  batch_size: 32
  num_steps: 800
  optimizer: adamw
  learning_rate: 1.0e-3
  lr_schedule: cosine
  warmup_steps: 25
  weight_decay: 1.0e-4
  disc_learning_rate: 1.0e-3
  # The flat layout of the results this benchmark's docs report (README demo, ablations,
  # learning curves): the layout changes the order in which the gradient norm is summed, and
  # 800 steps turn that into another run (per_leaf: EgoHMR 102.7 mm against 99.9, within the
  # 2.4 mm seed spread). egopw, echp and synthetic_paper take the faster per-leaf default.
  optimizer_layout: flat
  log_every: 25
  val_every: 400
  val_num_samples: 2
  val_max_frames: 64
  checkpoint_every: 400
  keep_checkpoints: 2
eval:
  num_samples: 10
  batch_size: 50
