# A shared budget for sweeps on the embedded synthetic data (defom_sweep --config, layered after
# each variant's own file): the quickstart's training scale, without model switches, so that every
# variant of configs/ablation/ keeps its own. 10 iterations because the scale-update variants run
# 8 scale updates first (train.scale_iters <= train.train_iters).
#   defom_sweep --configs configs/ablation --config configs/sweep_synthetic.yaml --steps 300 \
#       --out results/ablation_synthetic
# No Depth Anything V2 weights on a fresh machine: the DAv2 variants start from random DINOv2
# weights (set model.dav2_checkpoint to the real file for a meaningful comparison; ViT-L variants
# need the ViT-L file).
model:
  dav2_checkpoint: ''
data:
  roots:
    sceneflow: datasets/Synthetic
train:
  batch_size: 2
  num_steps: 300
  image_size: [64, 128]
  train_iters: 10
  channels_last: auto   # the faster layout on the running CPU for the model (default false, NCHW)
  num_workers: 2
  log_freq: 50
  save_ckpt_freq: 100000
  val_freq: 100000
eval:
  valid_iters: 12
  datasets: [things]
