# egopw: the paper's EgoPW setting (Table I). Real data; you supply the paths.
#
#   egohmr train --config egopw --workdir runs/egopw --set data.root=/data/EgoPW \
#       --set body.smpl_path=SMPL_NEUTRAL.pkl --set train.pretrained_encoder=data/resnet50.npz
#
# body.smpl_path is required: paper datasets are never scored with the procedural body.
#
# Paper, Section IV-B: two ResNet-50 encoders (384 x 384 image, 56 x 56 zoom), two conditional
# DDPMs with T = 10 and 3-stage MLP denoisers, Adam, learning rate 1e-4, 30 epochs; PA-MPJPE
# averaged over 10 samples per frame. Unstated details follow the authors' code (docs/references.md):
# batch 64, loss weights, gradient clipping 1.0. Their code uses AdamW (weight decay 1e-4) for
# 20 epochs instead: --set train.optimizer=adamw --set train.epochs=20.
#
# The EgoPW test set is the GlobalEgoMocap layout; evaluate a run on it with
#   egohmr evaluate runs/egopw --set data.dataset=globalegomocap --set data.root=/data/GlobalEgoMocap
data:
  dataset: egopw
  root: ""              # required: the EgoPW training set (root/<identity>/<seq>/pseudo_gt.pkl)
  weak_labels: null     # .npz from `egohmr convert-pare`, a .mat, or a folder of per-frame .mat
  calibration: null     # EgoPW fisheye calibration JSON (used by predict's overlays)
  image_size: 384
  zoom_size: 56
  zoom_fraction: 0.5
  normalize: minmax
  reduced_decode: true  # half-size JPEG decode: ~1.6x input frames/s, ~1 grey level (docs/benchmarks.md, Input pipeline)
  worker_count: 4
# Diffusion: the paper's setting (schema defaults: eps prediction, the paper's schedule, Eq. 7
# as printed). On the synthetic benchmark (docs/learning_curves.md, tiny model, 3 seeds) it
# trails the demo's x0 / linear-0.5 setting by 72 mm PA-MPJPE (a) at 500 steps but only 6.2 mm
# at 5,000, is ahead on the lower body from 4,000 steps (-3.9 mm at 5,000) and on the samples'
# mean, protocol (b) (92.8 vs 98.7 mm), while the demo's setting stops improving after
# 2,000-3,000 steps. A real run is tens of thousands of steps, so it keeps the paper's setting.
model: {}               # the schema defaults are the paper-size model
loss: {}                # the schema defaults are the authors' loss weights
train:
  batch_size: 64
  epochs: 30
  optimizer: adam
  learning_rate: 1.0e-4
  grad_clip: 1.0
  disc_learning_rate: 1.0e-4
  # ImageNet initialisation, as in the paper: the .npz that
  #   egohmr convert-weights resnet50-0676ba61.pth data/resnet50.npz
  # writes; pass it with --set train.pretrained_encoder=data/resnet50.npz (null: from scratch).
  pretrained_encoder: null
  val_every: 2000
  checkpoint_every: 2000
eval:
  num_samples: 10
  batch_size: 16
