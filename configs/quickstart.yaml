# The embedded default (scripts/quickstart.sh): the paper's baseline variant (RAFT-Stereo with 2
# correlation levels, no Depth Anything V2: a fresh machine has no DAv2 weights) trained on the
# synthetic Scene Flow tree that defom_synth writes (near scenes: --max-disp 32 --disp-shift 16,
# scripts/quickstart.sh; the README's curriculum table), at a small crop, for 800 steps: ~ten
# minutes on 2 CPU cores with AVX-512 (~2.3 samples/s, channels-last), 24-28 on 2 AVX2 cores
# (0.95-1.2 samples/s measured, NCHW: train.channels_last auto). Evaluated on the synthetic TEST
# split (the "things" protocol) and on the Aloe pair of opencv-doc (never a texture of the set).
# With checkpoints/depth_anything_v2_vits.pth present, train the full DEFOM model instead:
#   scripts/quickstart.sh --full
include: ablation/baseline.yaml
data:
  roots:
    sceneflow: datasets/Synthetic
train:
  name: quickstart
  # BatchNorm trains, as in every paper recipe (the baseline's context encoder has BatchNorm).
  # Measured in this budget (defom_sweep --grid train.bn_mode=train,frozen, one seed each,
  # channels-last on an AVX2 host, on a set that still had Aloe crops among its textures):
  #   train:  synthetic EPE 3.135, Bad1/2/3 63.91/41.67/29.95; Aloe EPE 3.675, 62.42/41.81/31.52
  #   frozen: synthetic EPE 3.072, Bad1/2/3 65.14/41.93/28.67; Aloe EPE 3.558, 65.41/44.30/33.56
  # Mixed and small (frozen 2-3 % lower EPE, train 2-3 points lower Aloe Bad-N): neither trains
  # this default clearly better, so it keeps the recipes' mode and exercises their path.
  bn_mode: train
  batch_size: 2
  num_steps: 800
  # 2.5x the Scene Flow recipe's 2e-4, for a run of 800 steps (on the unshifted set): Aloe EPE
  # 3.376 -> 3.083, Bad1/2/3 65.4/43.0/31.2 -> 56.7/37.2/28.1; synthetic EPE 3.112 -> 3.228,
  # Bad2 42.1 -> 38.8 (README).
  lr: 5.0e-4
  image_size: [64, 128]
  train_iters: 6
  channels_last: auto     # channels-last where faster (AVX-512: ~3x), NCHW elsewhere (AVX2: 1.2x faster)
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
