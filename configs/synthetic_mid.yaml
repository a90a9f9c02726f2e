# synthetic_mid: the demo's small EgoHMR (synthetic_tiny's model and losses) at 256 px, on a
# larger synthetic benchmark (more subjects, 256 px frames): a step between the 64 px demo and
# the accelerator-sized synthetic_paper that still trains on a 2-core CPU within an hour.
#
#   egohmr synth --config synthetic_mid           # writes data/synthetic_mid
#   egohmr train --config synthetic_mid --workdir runs/mid
#   egohmr evaluate runs/mid --mean-pose
#
# Time, measured on this 2-core machine while other jobs shared it (so an upper bound):
#   egohmr train --config synthetic_mid --set train.num_steps=20 --set train.warmup_steps=2
#   trained at 0.20-0.22 steps/s after the first step (which compiles, ~2 min), so the 500
#   steps below take about 500 / 0.205 = 41 min, plus the compile and two short validations:
#   about 45 min. Generating the set ran at about 1 frame/s here (64 frames: 72 s with start-up,
#   `egohmr synth --config synthetic_mid --frames 64`), so the 3,500 frames take about an hour
#   once, before training.
base: synthetic_tiny
synth:
  frame_size: 256
  subjects_train: 64
  subjects_val: 1
  subjects_test: 4
  frames_train: 3000
  frames_val: 100
  frames_test: 400
data:
  root: data/synthetic_mid
  image_size: 256
  zoom_size: 64
train:
  batch_size: 16
  num_steps: 500
  val_every: 250
  checkpoint_every: 250
