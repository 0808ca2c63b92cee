# The embedded default (scripts/quickstart.sh): the paper's baseline variant (RAFT-Stereo with 2
# correlation levels, no Depth Anything V2: a fresh machine has no DAv2 weights) trained on the
# synthetic Scene Flow tree that defom_synth writes, at a small crop, for 800 steps: about ten
# minutes on 2 CPU cores (~2.3 samples/s). Evaluated on the synthetic TEST split (the "things"
# protocol) and on the Aloe pair of opencv-doc.
# With checkpoints/depth_anything_v2_vits.pth present, train the full DEFOM model instead:
#   scripts/quickstart.sh --full
include: ablation/baseline.yaml
data:
  roots:
    sceneflow: datasets/Synthetic
train:
  name: quickstart
  batch_size: 2
  num_steps: 800
  image_size: [64, 128]
  train_iters: 6
  channels_last: true     # ~3x faster on CPU (see configs/sceneflow.yaml for the parity default)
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
