# The embedded default (scripts/quickstart.sh): the paper's baseline variant (RAFT-Stereo with 2
# correlation levels, no Depth Anything V2: a fresh machine has no DAv2 weights) trained on the
# synthetic Scene Flow tree that defom_synth writes (near scenes: --max-disp 32 --disp-shift 16,
# see scripts/quickstart.sh and docs/sweeps.md), at a small crop, for 800 steps. Evaluated on the
# synthetic TEST split (the "things" protocol) and on the Aloe pair of opencv-doc (never a
# texture of the set). docs/getting-started.md describes the run.
# With checkpoints/depth_anything_v2_vits.pth present, train the full DEFOM model instead:
#   scripts/quickstart.sh --full
include: ablation/baseline.yaml
data:
  roots:
    sceneflow: datasets/Synthetic
train:
  name: quickstart
  # BatchNorm trains, as in every paper recipe (the baseline's context encoder has BatchNorm),
  # so the quickstart exercises the recipes' code path. Compare the modes in this budget with
  # defom_sweep --config configs/quickstart.yaml --grid train.bn_mode=train,frozen (docs/training.md).
  bn_mode: train
  batch_size: 2
  num_steps: 800
  # 2.5x the Scene Flow recipe's 2e-4, for a run of only 800 steps (docs/sweeps.md compares them).
  lr: 5.0e-4
  image_size: [64, 128]
  train_iters: 6
  channels_last: auto     # the faster layout here: NCHW with Winograd (model.winograd auto) in fp32
  num_workers: 2
  log_freq: 50
  save_latest_ckpt_freq: 100
  save_ckpt_freq: 800
  val_freq: 100000
  checkpoint_dir: checkpoints
  log_dir: runs
eval:
  valid_iters: 12
  scale_iters: 0
  datasets: [things]
