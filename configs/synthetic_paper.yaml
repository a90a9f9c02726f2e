# synthetic_paper: the paper-size model and training recipe on a larger synthetic benchmark.
# Accelerator-sized (two ResNet-50s at 384 px); the synthetic data keeps it licence-free.
#
#   egohmr synth --config synthetic_paper         # writes data/synthetic_paper
#   egohmr train --config synthetic_paper --workdir runs/synthetic_paper
base: egopw
synth:
  seed: 0
  subjects_train: 16
  subjects_val: 2
  subjects_test: 4
  frames_train: 20000
  frames_val: 1000
  frames_test: 2000
  frame_size: 384
data:
  dataset: synthetic
  root: data/synthetic_paper
  worker_count: 4
