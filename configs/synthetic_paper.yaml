# synthetic_paper: the paper-size model and training recipe on a larger synthetic benchmark.
# Accelerator-sized (two ResNet-50s at 384 px); the synthetic data keeps it licence-free.
#
#   egohmr synth --config synthetic_paper         # writes data/synthetic_paper
#   egohmr train --config synthetic_paper --workdir runs/synthetic_paper
base: egopw
synth:
  # Many subjects in short clips (synthetic_tiny measured why: with 8 subjects in 20-frame clips
  # a network learns the training subjects, not the task).
  seed: 0
  subjects_train: 64
  seq_len: 5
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
